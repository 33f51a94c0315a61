"""Range-only tracking: model and filter, BeliefWrapper, SAC mode insertion gradient, SACBP's guarantee,
MCTS-DPW on an MDP with a known answer, smoke episodes of the belief-space agents."""
import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import agents
from cagefree.agents import sac
from cagefree.agents.mcts_dpw import DPWSettings, dpw_search
from cagefree.agents.sacbp import SACBPSettings, belief_cost, sample_observations, sacbp_step
from cagefree.models import target_tracking as tt
from conftest import smoke_episode

BELIEF = "cagefree/RangeOnlyTrackingBelief-v0"


def test_prior_entropy_and_layout():
    params = tt.TargetTrackingParams()
    assert float(jnp.max(tt.entropies(tt.prior(params)))) == pytest.approx(8.5417, abs=1e-4)
    layout = params.layout(np.random.default_rng(params.layout_seed))
    assert layout.shape == (20, 2)
    assert layout[:10].min() >= 0 and layout[:10].max() <= 10 and layout[10:].min() >= 20
    with pytest.raises(ValueError, match="noise"):
        tt.TargetTrackingParams(noise="other")
    assert tt.noise_variance(np.zeros(2), np.array([3.0, 4.0]), params, np) == pytest.approx(0.051)
    thesis = tt.TargetTrackingParams(noise="thesis")
    assert tt.noise_variance(np.zeros(2), np.array([3.0, 4.0]), thesis, np) == pytest.approx(0.035)


def test_belief_env_observation_roundtrip_and_info():
    env = gym.make(BELIEF, config={"max_steps": 5})
    obs, info = env.reset(seed=0)
    assert info["worst_entropy"] == pytest.approx(8.5417, abs=1e-4)
    model = env.unwrapped.model
    for _ in range(5):
        obs, reward, term, trunc, info = env.step(np.array([1.0, -0.5]))
    p, belief, t = model.split_belief_observation(obs)
    np.testing.assert_allclose(belief.cov, info["belief"].cov, rtol=1e-6)
    np.testing.assert_allclose(belief.mean, info["belief"].mean, rtol=1e-6)
    assert t == pytest.approx(1.0) and trunc
    assert info["worst_entropy"] == pytest.approx(float(jnp.max(tt.entropies(belief))), rel=1e-5)
    assert env.get_wrapper_attr("filter").model is model
    # the reward is the belief-space reward of the last step
    with pytest.raises(ValueError, match="shape"):
        model.split_belief_observation(obs[:-1])


def test_measurements_shrink_the_belief():
    env = gym.make(BELIEF)
    env.reset(seed=1)
    first = None
    for k in range(50):
        _, r, *_, info = env.step(np.array([0.0, 0.0]))
        first = first if first is not None else r
    assert info["worst_entropy"] < 8.5
    assert first > 0  # the first updates reduce h(b) a lot: positive reward


def _small_model(K=3):
    return tt.TargetTrackingModel(tt.TargetTrackingParams(num_targets=K, group_corners=((0.0, 0.0),)))


def _small_belief(K=3):
    rng = np.random.default_rng(0)
    return tt.prior(_small_model(K).params)._replace(mean=jnp.asarray(rng.uniform(0, 10, (K, 2)), jnp.float32),
                                                     cov=jnp.tile(4.0 * jnp.eye(2), (K, 1, 1)))


def test_mode_insertion_gradient_matches_finite_differences():
    """dJ/dε of SAC (from the autodiff adjoint) against finite differences of the cost with the sampled
    observations held fixed, for a perturbation on one dtc cell at several times."""
    model = _small_model()
    p0, b0 = jnp.array([5.0, 5.0]), _small_belief()
    T = 40  # 0.4 s: two updates
    U = jnp.zeros((T, 2)).at[:, 0].set(0.5)
    z = jnp.asarray(np.random.default_rng(0).standard_normal((T // 20, 3, 2)), jnp.float32)
    ys = sample_observations(model, p0, b0, U, z)
    cost = lambda U_: belief_cost(model, p0, b0, U_, ys)
    grad = jax.grad(cost)(U)
    rho = grad / model.params.dtc - model.control_cost_diag * U
    v = jnp.array([-1.5, 1.0])
    dtc = model.params.dtc
    c = model.control_cost_diag
    run_cost = lambda u: 0.5 * float(jnp.sum(c * u**2))

    def perturbed(k, delta):
        """J with v applied for delta seconds at the end of cell k and the nominal for the rest of it."""
        u_avg = U[k] + (delta / dtc) * (v - U[k])      # same position increment as the switched control
        J = float(cost(U.at[k].set(u_avg)))
        return J - run_cost(u_avg) * dtc + run_cost(v) * delta + run_cost(U[k]) * (dtc - delta)

    for k in (3, 17, 25):
        predicted = float(sac.mode_insertion_gradient(rho[k], v, U[k], c))
        J0 = float(cost(U))
        d1, d2 = 0.2 * dtc, 0.4 * dtc
        D1, D2 = (perturbed(k, d1) - J0) / d1, (perturbed(k, d2) - J0) / d2
        assert 2 * D1 - D2 == pytest.approx(predicted, rel=2e-2, abs=1e-2)


def test_sacbp_is_no_worse_than_its_nominal_in_expectation():
    model = _small_model()
    settings = SACBPSettings(num_samples=10)
    p0, b0 = jnp.array([5.0, 5.0]), _small_belief()
    T = 200
    U = jnp.zeros((T, 2))
    rng = np.random.default_rng(3)
    z = jnp.asarray(rng.standard_normal((10, T // 20, 3, 2)), jnp.float32)
    U_new, pert, _ = sacbp_step(model, settings, p0, b0, U, z)
    assert float(pert.score) < 0 and not np.allclose(U_new, U)
    fresh = jnp.asarray(rng.standard_normal((300, T // 20, 3, 2)), jnp.float32)

    def expected(U_):
        ys = jax.vmap(lambda zj: sample_observations(model, p0, b0, U_, zj))(fresh)
        return np.asarray(jax.vmap(lambda y: belief_cost(model, p0, b0, U_, y))(ys))

    new, old = expected(U_new), expected(U)
    diff = new - old  # common random numbers
    assert diff.mean() <= 2 * diff.std(ddof=1) / np.sqrt(len(diff))


class _Bandit2:
    """Two steps. 'safe' pays 0.5 for sure; 'risky' pays 1 with probability 0.3; the second step pays
    2 after 'safe' whatever the action and 0 after 'risky'. The optimal first action is 'safe' (2.5 vs 0.3)."""

    actions = ["safe", "risky"]

    def step(self, state, action, rng):
        if state == "start":
            if action == "safe":
                return "after_safe", 0.5
            return "after_risky", float(rng.random() < 0.3)
        return "end", 2.0 if state == "after_safe" else 0.0


def test_mcts_dpw_finds_the_optimal_first_action():
    settings = DPWSettings(depth=2, n_iterations=200, exploration_constant=1.0, k_state=1.0, alpha_state=0.5)
    wins = 0
    for seed in range(10):
        index, stats = dpw_search(_Bandit2(), "start", settings, np.random.default_rng(seed))
        wins += _Bandit2.actions[index] == "safe"
        assert stats["root_visits"] == 200
    assert wins == 10
    assert stats["q"][0] == pytest.approx(2.5, abs=1e-9)


@pytest.mark.parametrize("name,settings", [("sacbp", {"num_samples": 3}), ("greedy", {}),
                                           ("mcts_dpw", {"n_iterations": 4, "depth": 3}), ("random", {})])
def test_belief_agent_smoke_and_evaluate_policy(name, settings):
    from stable_baselines3.common.evaluation import evaluate_policy

    env = gym.make(BELIEF, config={"max_steps": 6})
    agent = agents.make(name, env, **settings)
    smoke_episode(agent, env)
    action = agent.act(env.reset(seed=1)[0])
    if name == "greedy":
        assert np.linalg.norm(action) == pytest.approx(1.0, rel=1e-4)
    mean, _ = evaluate_policy(agent, env, n_eval_episodes=1, warn=False)
    assert np.isfinite(mean)


def test_tracking_evaluation_rows():
    from cagefree.evaluation import evaluate

    rows = evaluate("greedy", BELIEF, episodes=1, seed=0, config={"max_steps": 260})
    r = rows[0]
    assert len(r["worst_entropy_curve"]) == 260 and r["worst_entropy_t50"] == r["worst_entropy_curve"][249]
    assert np.isnan(r["worst_entropy_t100"]) and r["worst_entropy_final"] == r["worst_entropy_curve"][-1]
