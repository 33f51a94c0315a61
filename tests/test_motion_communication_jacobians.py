"""Closed-form Jacobians of the motion-communication model against jax.jacfwd, and the MHEKF steps using them."""
import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree.filters.mhekf import mhekf_predict, mhekf_update
from cagefree.geometry import so3_exp, so3_right_jacobian, so3_right_jacobian_inv
from cagefree.models import motion_communication as mc

P = mc.MotionCommunicationParams()
ACTIONS = np.arange(P.num_actions)


def random_states(n: int, seed: int = 0) -> np.ndarray:
    """(n, 9) float64 states: |ω| log-uniform in [1e-6, 3] rad (plus ω = 0 and tiny ω), the receiver anywhere
    near the trajectory, the sender in front of the camera, beside it (outside the field of view) or behind."""
    rng = np.random.default_rng(seed)
    axis = rng.standard_normal((n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    w = axis * 10.0 ** rng.uniform(-6.0, math.log10(3.0), (n, 1))
    w[:3] = [[0.0, 0.0, 0.0], [1e-9, -2e-9, 0.0], [0.0, 0.0, 3.0]]
    t = rng.uniform(-5.0, 5.0, (n, 3))
    depth = np.where(rng.random(n) < 0.8, rng.uniform(0.3, 8.0, n), rng.uniform(-4.0, -0.3, n))
    side = rng.uniform(-1.0, 1.0, (n, 2)) * np.where(rng.random((n, 1)) < 0.5, 0.5, 6.0) * np.abs(depth)[:, None]
    pb = np.concatenate([depth[:, None], side], axis=1)                 # body-frame sender position
    x = t + np.einsum("nij,nj->ni", np.stack([so3_exp(wi, np) for wi in w]), pb)
    return np.concatenate([w, t, x], axis=1)


def _joint(s, jac):
    """(35, 9, 9): every action's ∂joint_step/∂s (closed form if ``jac`` else jacfwd) at one state."""
    if jac:
        return jax.vmap(lambda a: mc.joint_step_jacobian(s, a, 2, 1, P))(ACTIONS)
    return jax.vmap(lambda a: jax.jacfwd(lambda s_: mc.joint_step(s_, a, 2, 1, P))(s))(ACTIONS)


def _measure(s, jac):
    return mc.measure_jacobian(s, P) if jac else jax.jacfwd(lambda s_: mc.measure(s_, P)[0])(s)


def _jacobians(states, dtype, jac: bool):
    """Both Jacobians at every state, (n, 35, 9, 9) over the actions and (n, 2, 9), closed form or jacfwd."""
    s = jnp.asarray(states, dtype)
    J = jax.jit(jax.vmap(lambda s_: _joint(s_, jac)))(s)
    G = jax.jit(jax.vmap(lambda s_: _measure(s_, jac)))(s)
    assert J.dtype == G.dtype == dtype and J.shape == (len(s), 35, 9, 9) and G.shape == (len(s), 2, 9)
    assert np.all(np.isfinite(J)) and np.all(np.isfinite(G))
    return np.asarray(J, np.float64), np.asarray(G, np.float64)


def _error(A, B):
    """Max |A − B| relative to 1 + the largest |B| of the same matrix."""
    scale = 1.0 + np.max(np.abs(B), axis=(-2, -1), keepdims=True)
    return float(np.max(np.abs(A - B) / scale))


def test_jacobians_match_jacfwd_in_float32():
    states = random_states(400)
    (J, G), (Jf, Gf) = _jacobians(states, jnp.float32, True), _jacobians(states, jnp.float32, False)
    assert _error(J, Jf) < 2e-4 and _error(G, Gf) < 3e-4, (_error(J, Jf), _error(G, Gf))
    with jax.enable_x64(True):
        J64, G64 = _jacobians(states, jnp.float64, False)
    # the closed form is the more accurate one in float32: jacfwd of so3_exp loses digits in (1 − cos θ)/θ²
    assert _error(J, J64) <= _error(Jf, J64) and _error(G, G64) <= _error(Gf, G64)
    assert _error(J, J64) < 1e-6 and _error(G, G64) < 1e-5, (_error(J, J64), _error(G, G64))


def test_jacobians_match_jacfwd_in_float64_and_in_numpy():
    states = random_states(400, seed=1)
    with jax.enable_x64(True):
        (J, G), (Jf, Gf) = _jacobians(states, jnp.float64, True), _jacobians(states, jnp.float64, False)
        assert _error(J, Jf) < 1e-11 and _error(G, Gf) < 1e-11, (_error(J, Jf), _error(G, Gf))
        for s in states[:20]:
            for a in (0, 17, 34):
                np.testing.assert_allclose(mc.joint_step_jacobian(s, a, 0, 0, P, np),
                                           mc.joint_step_jacobian(jnp.asarray(s), a, 0, 0, P), atol=1e-12)
            np.testing.assert_allclose(mc.measure_jacobian(s, P, np), mc.measure_jacobian(jnp.asarray(s), P),
                                       rtol=1e-12, atol=1e-12)


def test_right_jacobians_are_inverse_and_smooth_at_zero():
    for w in random_states(50, seed=2)[:, :3]:
        np.testing.assert_allclose(so3_right_jacobian(w, np) @ so3_right_jacobian_inv(w, np), np.eye(3),
                                   atol=1e-12)
    d = jax.jacfwd(lambda w: jnp.stack([so3_right_jacobian(w), so3_right_jacobian_inv(w)]))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(d)))


@pytest.fixture(scope="module")
def env_belief():
    obs, _ = gym.make("cagefree/MotionCommunicationBelief-v0").reset(seed=3)
    model = mc.MotionCommunicationModel(P)
    k, belief, _ = model.split_belief_observation(obs)
    return model, k, jax.tree.map(jnp.asarray, belief)


def _jacfwd_transition(k, belief, a, z):
    """``belief_transition`` with jax.jacfwd linearisations (the reference)."""
    Q = jnp.diag(jnp.asarray(P.process_noise_diag, belief.mean.dtype))
    predicted = mhekf_predict(belief, lambda s, u, m: mc.joint_step(s, u[0], u[1], m, P), Q, (a, k))
    pixel, visible = mc.sample_measurement(predicted, z, P)
    R = jnp.asarray(P.measurement_noise_cov, belief.mean.dtype)
    nxt = mhekf_update(predicted, lambda s: mc.measure(s, P)[0], R, pixel, visible)
    return (k + 1) % P.waypoints_per_lap, nxt, mc.entropy_reward(belief, nxt, P)


def test_transition_with_closed_form_jacobians_equals_jacfwd(env_belief):
    model, k, belief = env_belief
    fast, ref = jax.jit(model.belief_transition), jax.jit(_jacfwd_transition)
    rng = np.random.default_rng(4)
    for a in (0, 3, 17, 34):
        for _ in range(3):
            z = jnp.asarray(rng.standard_normal(12), jnp.float32)
            out, expected = fast(k, belief, jnp.int32(a), z), ref(k, belief, jnp.int32(a), z)
            assert jax.tree.structure(out) == jax.tree.structure(expected)
            for x, y in zip(jax.tree.leaves(out), jax.tree.leaves(expected)):
                assert x.shape == y.shape and x.dtype == y.dtype
                np.testing.assert_allclose(x, y, rtol=2e-4, atol=2e-5 * (1.0 + float(jnp.max(jnp.abs(y)))))
            assert not np.allclose(out[1].mean, belief.mean)
