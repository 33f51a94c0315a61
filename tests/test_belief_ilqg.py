"""Belief iLQG: the separation principle on an LQG belief problem, failures reported (not raised), the solve
cache, settings, and a smoke episode on the plate."""
import math
from dataclasses import dataclass

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import agents
from cagefree.agents.belief_ilqg import BeliefILQG, BeliefILQGSettings, belief_ilqg_solve, cache_folder
from cagefree.evaluation import evaluate
from cagefree.protocols import FlatBeliefModel

BELIEF = "cagefree/ObjectManipulationBelief-v0"
N, M = 2, 1      # state, control
T = 8


@dataclass(frozen=True)
class LQGBelief:
    """x⁺ = A x + B u + w, w ~ N(0, Qw); y = C x + v, v ~ N(0, R); a Kalman filter's belief b = (x̂, vec Σ)
    (prediction, then the update with y); cost ½x̂ᵀQx̂ + ½tr(QΣ) + ½uᵀRu·… per step, terminal ½x̂ᵀQf x̂ +
    ½tr(QfΣ). A ``FlatBeliefModel``; matrices as nested tuples (hashable)."""

    A: tuple = ((1.0, 0.1), (0.0, 1.0))
    B: tuple = ((0.0,), (0.1,))
    C: tuple = ((1.0, 0.0),)
    Qw: tuple = ((0.01, 0.0), (0.0, 0.02))
    R: tuple = ((0.1,),)
    Q: tuple = ((2.0, 0.0), (0.0, 0.5))
    Ru: tuple = ((0.3,),)
    Qf: tuple = ((5.0, 0.0), (0.0, 1.0))
    dt: float = 0.1
    u_max: float = 100.0

    action_low = property(lambda self: np.full(M, -self.u_max, np.float32))
    action_high = property(lambda self: np.full(M, self.u_max, np.float32))
    observation_noise_shape = (1,)
    flat_stochastic_dims = (0, 1)

    def mat(self, name, dtype):
        return jnp.asarray(getattr(self, name), dtype)

    def split_belief_observation(self, obs):
        obs = np.asarray(obs, np.float32)
        if obs.shape != (N + N * N + 1,):
            raise ValueError(f"bad shape {obs.shape}")
        return np.zeros(0, np.float32), (obs[:N], obs[N:-1].reshape(N, N)), float(obs[-1])

    def flat_belief(self, r, belief):
        mean, cov = belief
        return jnp.concatenate([jnp.asarray(mean), jnp.asarray(cov).reshape(-1)])

    def flat_belief_step(self, b, u, z):
        d = b.dtype
        A, B, C = self.mat("A", d), self.mat("B", d), self.mat("C", d)
        x, P = b[:N], b[N:].reshape(N, N)
        P = A @ P @ A.T + self.mat("Qw", d)
        S = C @ P @ C.T + self.mat("R", d)
        K = P @ C.T @ jnp.linalg.inv(S)
        x = A @ x + B @ u + K @ jnp.linalg.cholesky(S) @ z
        P = (jnp.eye(N, dtype=d) - K @ C) @ P
        return jnp.concatenate([x, (0.5 * (P + P.T)).reshape(-1)])

    def flat_belief_cost(self, b, u):
        Q = self.mat("Q", b.dtype)
        x, P = b[:N], b[N:].reshape(N, N)
        return 0.5 * (x @ Q @ x + jnp.trace(Q @ P) + u @ self.mat("Ru", b.dtype) @ u)

    def flat_terminal_cost(self, b):
        Qf = self.mat("Qf", b.dtype)
        x, P = b[:N], b[N:].reshape(N, N)
        return 0.5 * (x @ Qf @ x + jnp.trace(Qf @ P))

    def flat_belief_error(self, b, b_ref):
        return b - b_ref

    def flat_belief_is_valid(self, b):
        P = b[N:].reshape(N, N)
        return jnp.all(jnp.isfinite(b)) & jnp.all(jnp.isfinite(jnp.linalg.cholesky(0.5 * (P + P.T))))

    def flat_nominal_policy(self, b):
        return jnp.zeros(M, b.dtype)  # the solve starts from u = 0


def separation_answer(model: LQGBelief, x0, P0, T):
    """LQR on the mean, the Kalman covariance recursion (control independent), the expected cost
    ½x̂₀ᵀP₀x̂₀ + Σ_k [½tr(QΣ_k) + ½tr(P_{k+1} K_k S_k K_kᵀ)] + ½tr(QfΣ_T)."""
    A, B, C, Qw, R, Q, Ru, Qf = (np.asarray(getattr(model, k), float) for k in
                                 ("A", "B", "C", "Qw", "R", "Q", "Ru", "Qf"))
    covs, spreads, P = [P0], [], P0
    for _ in range(T):
        G = A @ P @ A.T + Qw
        S = C @ G @ C.T + R
        K = G @ C.T @ np.linalg.inv(S)
        spreads.append(K @ S @ K.T)
        P = (np.eye(N) - K @ C) @ G
        covs.append(P)
    V, gains, values = Qf, [None] * T, [None] * (T + 1)
    values[T] = Qf
    for k in reversed(range(T)):
        gains[k] = -np.linalg.solve(Ru + B.T @ V @ B, B.T @ V @ A)
        V = Q + A.T @ V @ A + A.T @ V @ B @ gains[k]
        values[k] = V
    x, xs, us = x0, [x0], []
    for k in range(T):
        us.append(gains[k] @ x)
        x = A @ x + B @ us[-1]
        xs.append(x)
    cost = 0.5 * x0 @ values[0] @ x0 + 0.5 * np.trace(Qf @ covs[T]) + sum(
        0.5 * np.trace(Q @ covs[k]) + 0.5 * np.trace(values[k + 1] @ spreads[k]) for k in range(T))
    return np.array(gains), np.array(xs), np.array(us), np.array(covs), cost


X0, P0 = np.array([1.0, -0.5]), np.array([[0.5, 0.1], [0.1, 0.3]])
B0 = np.concatenate([X0, P0.reshape(-1)])


def test_lqg_belief_ilqg_is_the_separation_principle_answer():
    model = LQGBelief()
    assert isinstance(model, FlatBeliefModel)
    settings = BeliefILQGSettings(horizon_steps=T, linearize_batch=None)
    with jax.enable_x64(True):
        sol = jax.jit(lambda b: belief_ilqg_solve(model, settings.options(), T, b))(jnp.asarray(B0))
        sol = jax.tree_util.tree_map(np.asarray, sol)
    gains, xs, us, covs, cost = separation_answer(model, X0, P0, T)
    assert bool(sol.converged) and int(sol.iterations) <= 2        # one Newton step solves an LQ problem
    np.testing.assert_allclose(sol.L[:, :, :N], gains, atol=1e-8)   # the LQR gain on the mean ...
    np.testing.assert_allclose(sol.L[:, :, N:], 0.0, atol=1e-8)     # ... and none on the covariance
    np.testing.assert_allclose(sol.U, us, atol=1e-8)
    np.testing.assert_allclose(sol.X[:, :N], xs, atol=1e-8)
    np.testing.assert_allclose(sol.X[:, N:].reshape(T + 1, N, N), covs, atol=1e-10)  # the Kalman recursion
    np.testing.assert_allclose(sol.dl, 0.0, atol=1e-6)
    assert float(sol.value) == pytest.approx(cost, rel=1e-9)       # expected cost, the mean's spread included
    assert float(sol.expected_cost) == pytest.approx(cost, rel=1e-9)


def _agent(model=None, **settings):
    model = model or LQGBelief()
    box = gym.spaces.Box(-np.inf, np.inf, (N + N * N + 1,), np.float32)
    action = gym.spaces.Box(model.action_low, model.action_high, dtype=np.float32)
    return BeliefILQG(model, action, box, BeliefILQGSettings(horizon_steps=T, linearize_batch=None, **settings))


def _obs(b=B0, t=0.0):
    return np.concatenate([b, [t]]).astype(np.float32)


def test_agent_applies_the_affine_feedback(tmp_path):
    agent = _agent(cache=str(tmp_path))
    agent.reset(seed=0)
    u0 = agent.act(_obs())
    info = agent.last_info
    assert info["source"] == "solved" and info["converged"] and not info["failed"] and info["policy"] == "belief_ilqg"
    gains, xs, us, _, cost = separation_answer(LQGBelief(), X0, P0, T)
    np.testing.assert_allclose(u0, us[0], atol=1e-5)
    assert info["expected_cost"] == pytest.approx(cost, rel=1e-5)
    # a belief off the nominal at step 3: ū_3 + L_3 (b − b̄_3), the covariance part without effect
    b = B0.copy()
    b[:N] = xs[3] + np.array([0.2, -0.1])
    b[N:] = B0[N:] + 0.05
    u3 = agent.act(_obs(b, 3 * 0.1))
    assert agent.last_info["step"] == 3
    np.testing.assert_allclose(u3, us[3] + gains[3] @ np.array([0.2, -0.1]), atol=1e-4)
    agent.act(_obs(b, T * 0.1))  # past the horizon: the nominal controller
    assert agent.last_info["policy"] == "nominal (beyond the horizon)" and not agent.last_info["failed"]


def test_solve_cache_hit_and_miss(tmp_path):
    first = _agent(cache=str(tmp_path))
    first.reset(seed=0)
    first.act(_obs())
    assert first.last_info["source"] == "solved"
    files = list((tmp_path / "belief_ilqg").glob("*.npz"))
    assert len(files) == 1 and not list((tmp_path / "belief_ilqg").glob("*.tmp"))
    first.reset(seed=1)
    first.act(_obs())
    assert first.last_info["source"] == "memory"
    second = _agent(cache=str(tmp_path))            # another agent (process): from disk, the same policy
    second.reset(seed=0)
    second.act(_obs())
    assert second.last_info["source"] == "disk cache"
    for k in ("X", "U", "L", "dl"):
        np.testing.assert_array_equal(getattr(second._episode, k), getattr(first._episode, k))
    assert second.last_info["solve_time"] == pytest.approx(first._episode.solve_time)
    other = _agent(cache=str(tmp_path), tolerance=1e-3)   # other settings: a miss
    other.reset(seed=0)
    other.act(_obs())
    assert other.last_info["source"] == "solved"
    moved = _agent(cache=str(tmp_path))             # another first belief: a miss
    moved.reset(seed=0)
    moved.act(_obs(np.concatenate([X0 + 0.5, P0.reshape(-1)])))
    assert moved.last_info["source"] == "solved"
    assert len(list((tmp_path / "belief_ilqg").glob("*.npz"))) == 3
    files[0].write_bytes(b"not a policy")           # a broken entry is ignored (and replaced)
    broken = _agent(cache=str(tmp_path))
    broken.reset(seed=0)
    with pytest.warns(UserWarning, match="invalid belief iLQG cache entry"):
        broken.act(_obs())
    assert broken.last_info["source"] == "solved"
    off = _agent(cache="off")
    off.reset(seed=0)
    off.act(_obs())
    assert off.last_info["source"] == "solved" and cache_folder("off") is None


@pytest.mark.parametrize("model,what", [
    (LQGBelief(Qw=((0.0, 0.0), (0.0, -1.0))), "diverged"),             # a finite covariance, not PD
    (LQGBelief(A=((1e200, 0.0), (0.0, 1e200))), "diverged"),           # the belief overflows
])
def test_a_failed_solve_is_reported_and_the_nominal_acts(model, what):
    agent = _agent(model, cache="off")
    agent.reset(seed=0)
    u = agent.act(_obs())
    info = agent.last_info
    assert info["failed"] and what in info["failure"] and info["policy"] == "nominal (fallback)"
    np.testing.assert_array_equal(u, np.zeros(M))   # the nominal controller's action
    agent.act(_obs(t=0.1))
    assert agent.last_info["failed"] and "nominal controller" in agent.last_info["failure"]


@pytest.mark.parametrize("settings", [{"horizon_steps": 0}, {"horizon_steps": 1001}, {"max_iterations": 0},
                                      {"tolerance": -1.0}, {"linearize_batch": 0}, {"float64": 1},
                                      {"no_such_key": 1}, {"max_evaluations": 0},
                                      {"line_search_value": "cost"}, {"cache": 3}])
def test_bad_settings_raise(settings):
    env = gym.make(BELIEF, config={"max_steps": 2})
    with pytest.raises(ValueError):
        agents.make("belief_ilqg", env, **settings)


def test_needs_a_belief_env_and_a_flat_belief_model():
    with pytest.raises(ValueError, match="belief env"):
        agents.make("belief_ilqg", gym.make("cagefree/ObjectManipulation-v0"))
    with pytest.raises(ValueError, match="FlatBeliefModel"):
        agents.make("belief_ilqg", gym.make("cagefree/RangeOnlyTrackingBelief-v0"))


def test_manipulation_model_flat_belief_is_the_env_filter():
    """The flat step at the observation the env's filter received equals the env's belief after the step."""
    from cagefree.filters import flatten
    from cagefree.models import manipulation as mp

    model = mp.ManipulationModel()
    filt = mp.make_filter(model)
    belief, _, _ = filt.initial(np.zeros(mp.SENSOR_DIM + 1, np.float32))
    u = np.array([1.0, -0.5, 0.3], np.float32)
    y = np.asarray(mp.sensor(mp.initial_state(model.params, xp=jnp), jnp.asarray(u)))
    post, _, reward, _ = filt.step(belief, u, np.concatenate([y, [0.2]]).astype(np.float32))
    b = model.flat_belief(None, belief)
    predicted = model.flat_belief_step(b, u, jnp.zeros(mp.SENSOR_DIM))  # z = 0: the most likely reading
    # the reading y ↔ z: y = h(µ⁻) + chol(S) z; solve for z from the env's update
    from cagefree.filters import cd_ekf_predict
    pred = cd_ekf_predict(belief, u, mp.dynamics, model.process_noise, model.dtc, model.params.substeps)
    H = jax.jacfwd(lambda x: mp.sensor(x, u))(pred.mean)
    S = H @ pred.cov @ H.T + model.sensor_noise
    innovation = jnp.asarray(y) - mp.sensor(pred.mean, u)
    innovation = innovation.at[mp.THETA].set(jnp.mod(innovation[mp.THETA] + math.pi, 2 * math.pi) - math.pi)
    z = jax.scipy.linalg.solve_triangular(jnp.linalg.cholesky(S), innovation, lower=True)
    stepped = np.array(model.flat_belief_step(b, u, z))
    stepped[mp.THETA] %= 2 * math.pi
    np.testing.assert_allclose(stepped[:mp.STATE_DIM], np.asarray(post.mean), atol=1e-4)
    np.testing.assert_allclose(stepped[mp.STATE_DIM:], np.asarray(post.cov).reshape(-1), rtol=1e-3, atol=1e-5)
    np.testing.assert_allclose(np.asarray(predicted[mp.STATE_DIM:]), np.asarray(post.cov).reshape(-1),
                               rtol=1e-3, atol=1e-5)  # the covariance does not depend on the reading
    assert float(model.flat_belief_cost(b, jnp.asarray(u))) == pytest.approx(-reward, rel=1e-5)
    assert bool(model.flat_belief_is_valid(b)) and not bool(model.flat_belief_is_valid(b.at[20].set(-50.0)))
    assert flatten(belief).shape == (mp.FLAT_DIM,)


def test_smoke_episode_on_the_plate():
    """A short horizon and few evaluations through the evaluation loop: finite residuals, the solve reported."""
    steps = 3

    def make(env):
        return agents.make("belief_ilqg", env, horizon_steps=steps, max_evaluations=2, cache="off")

    rows = evaluate(make, BELIEF, episodes=1, seed=0, config={"max_steps": steps})
    assert len(rows) == 1 and rows[0]["length"] == steps
    assert np.isfinite(rows[0]["residual_norm_final"]) and rows[0]["failed_mean"] == 0.0
