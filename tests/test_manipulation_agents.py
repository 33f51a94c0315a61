"""The belief planners on the plate (general belief dynamics): SAC's mode insertion gradient against finite
differences, SACBP's guarantee over its nominal, the position controller, smoke episodes."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import agents
from cagefree.agents import sac
from cagefree.agents.sacbp import SACBPSettings, belief_cost, sacbp_step, sample_observations
from cagefree.models import manipulation as mp
from conftest import smoke_episode

BELIEF = "cagefree/ObjectManipulationBelief-v0"
MODEL = mp.ManipulationModel()
R0 = jnp.zeros(3)


def _belief():
    """A belief part-way through an episode: near the start pose, parameters still uncertain."""
    b = mp.prior(MODEL.params)
    mean = b.mean.at[:6].set(jnp.array([1.4, 0.9, 5.6, -0.2, -0.1, 0.1]))
    return b._replace(mean=mean, cov=b.cov * 0.2)


def test_mode_insertion_gradient_matches_finite_differences_for_the_belief_flow():
    """dJ/dε from the autodiff adjoint of the CD-EKF belief flow (control enters the mean and, through A, the
    covariance) against Richardson finite differences of the cost with the sampled observations fixed."""
    b0, T = _belief(), 20  # 0.2 s: one update
    U = jnp.tile(jnp.array([0.5, -0.3, 0.2]), (T, 1))
    z = jnp.asarray(np.random.default_rng(0).standard_normal((1, 9)), jnp.float32)
    ys = sample_observations(MODEL, R0, b0, U, z)
    with jax.enable_x64(True):
        U64, ys64, b64 = U.astype(jnp.float64), ys.astype(jnp.float64), jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float64), b0)
        cost = jax.jit(lambda U_: belief_cost(MODEL, R0.astype(jnp.float64), b64, U_, ys64))
        dtc, c = MODEL.dtc, MODEL.control_cost_diag.astype(jnp.float64)
        rho = jax.grad(cost)(U64) / dtc - c * U64
        v = jnp.array([-1.5, 1.0, 0.8])
        run = lambda u: 0.5 * float(jnp.sum(c * u**2))
        J0 = float(cost(U64))

        def perturbed(k, delta):
            u_avg = U64[k] + (delta / dtc) * (v - U64[k])
            return float(cost(U64.at[k].set(u_avg))) - run(u_avg) * dtc + run(v) * delta + run(U64[k]) * (dtc - delta)

        for k in (3, 12):  # not the last cell before the update (19): see ManipulationModel.belief_flow
            predicted = float(sac.mode_insertion_gradient(rho[k], v, U64[k], c))
            d1, d2 = 0.01 * dtc, 0.02 * dtc
            estimate = 2 * (perturbed(k, d1) - J0) / d1 - (perturbed(k, d2) - J0) / d2
            assert estimate == pytest.approx(predicted, rel=2e-3, abs=1e-3)


def test_sacbp_is_no_worse_than_its_nominal_in_expectation():
    settings = SACBPSettings(horizon_s=0.4, num_samples=10, epsilon=0.04, tcalc=0.15)
    b0, T = _belief(), 40
    rng = np.random.default_rng(3)
    z = jnp.asarray(rng.standard_normal((10, 2, 9)), jnp.float32)
    U0 = jnp.zeros((T, 3))
    U_new, pert, _ = jax.jit(lambda U_, z_: sacbp_step(MODEL, settings, R0, b0, U_, z_))(U0, z)
    nominal = U0.at[:20].set(MODEL.nominal_policy(R0, b0))  # what the step planned around
    assert float(pert.score) < 0 and not np.allclose(U_new, nominal)
    # SACBP's objective: fresh observation sequences sampled along the nominal, held fixed (common samples)
    fresh = jnp.asarray(rng.standard_normal((300, 2, 9)), jnp.float32)
    ys = jax.jit(jax.vmap(lambda zj: sample_observations(MODEL, R0, b0, nominal, zj)))(fresh)
    cost = jax.jit(lambda U_: jax.vmap(lambda y: belief_cost(MODEL, R0, b0, U_, y))(ys))
    diff = np.asarray(cost(U_new) - cost(nominal))
    assert diff.mean() <= 2 * diff.std(ddof=1) / np.sqrt(len(diff))


def test_position_controller_is_the_authors():
    mean = np.array(mp.prior(MODEL.params).mean).copy()
    mean[:3] = [1.0, -4.0, 0.5]
    u = np.asarray(mp.position_controller(jnp.asarray(mean), MODEL.params))
    np.testing.assert_allclose(u, [-1.0, 3.0, -0.5 * (0.5 - np.pi)], rtol=1e-6)  # f clipped to ±3


@pytest.mark.parametrize("name,settings", [
    ("sacbp", {"num_samples": 2, "horizon_s": 0.4}), ("position_controller", {}),
    ("mcts_dpw", {"n_iterations": 6, "depth": 2, "grid_points": 3})])
def test_belief_agent_smoke_and_evaluate_policy(name, settings):
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make(BELIEF, config={"max_steps": 4})
    agent = agents.make(name, env, **settings)
    info, _ = smoke_episode(agent, env)
    for key in ("residual_norm", "mass_error", "moment_error", "attachment_error", "friction_error"):
        assert np.isfinite(info[key])
    mean, _ = evaluate_policy(agent, env, n_eval_episodes=1, warn=False)
    assert np.isfinite(mean)


def test_non_physical_estimates_never_crash_the_episode():
    """A prior that puts the mass near zero (and allows negative estimates) still runs a finite episode."""
    prior_mean = list(mp.ManipulationParams().prior_mean)
    prior_mean[6], prior_mean[7] = 0.02, 0.02
    env = gym.make(BELIEF, config={"prior_mean": prior_mean, "max_steps": 10})
    obs, _ = env.reset(seed=0)
    for _ in range(10):
        obs, reward, _, _, info = env.step(env.action_space.high)
        assert np.all(np.isfinite(obs)) and np.isfinite(reward) and not info["filter_failed"]
        params = info["belief"].mean[6:]  # projected onto physical plates
        assert params[0] >= 0.2 - 1e-6 and params[1] >= 0.05 - 1e-6 and 0 <= params[4] <= mp.MAX_FRICTION
