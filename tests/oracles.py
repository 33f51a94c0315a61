"""Closed-form references for the planner tests: a linear-quadratic-Gaussian model and its LEQG solution."""
from __future__ import annotations

from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class LQGParams:
    kl: float = 0.0


@dataclass(frozen=True, eq=False)
class LinearModel:
    """x⁺ = A x + B u + w, w ~ N(0, W); cost ½xᵀQx + ½uᵀRu, terminal ½xᵀQf x. Planner-model protocol."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    Qf: np.ndarray
    Wm: np.ndarray
    dt: float = 0.1
    u_max: float = 10.0
    params: LQGParams = field(default_factory=LQGParams)

    @property
    def state_dim(self):
        return self.A.shape[0]

    @property
    def action_dim(self):
        return self.B.shape[1]

    @property
    def noise_cov(self):
        return jnp.asarray(self.Wm, jnp.float32)

    @property
    def action_low(self):
        return -self.u_max * np.ones(self.action_dim, np.float32)

    @property
    def action_high(self):
        return self.u_max * np.ones(self.action_dim, np.float32)

    def split_observation(self, obs):
        return np.asarray(obs[:-1], np.float32), float(obs[-1])

    def dynamics(self, x, u, t):
        return jnp.asarray(self.A, jnp.float32) @ x + jnp.asarray(self.B, jnp.float32) @ u

    def cost(self, x, u, t):
        return 0.5 * x @ jnp.asarray(self.Q, jnp.float32) @ x + 0.5 * u @ jnp.asarray(self.R, jnp.float32) @ u

    def terminal_cost(self, x, t):
        return 0.5 * x @ jnp.asarray(self.Qf, jnp.float32) @ x

    def sample_true_noise(self, key, shape):
        return jnp.zeros((*shape, self.state_dim))


def random_lqg(seed=0, n=3, m=2, w=0.05):
    rng = np.random.default_rng(seed)
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = 0.3 * rng.standard_normal((n, m))
    return LinearModel(A, B, np.diag(rng.uniform(0.5, 2.0, n)), np.diag(rng.uniform(0.1, 0.5, m)), 3 * np.eye(n),
                       w * np.eye(n))


def leqg_riccati(model: LinearModel, T: int, theta: float):
    """Whittle's risk-sensitive Riccati recursion: gains K_k (u = K x) and P_0, or None past breakdown."""
    A, B, Q, R, W = model.A, model.B, model.Q, model.R, model.Wm
    n = A.shape[0]
    P = model.Qf.copy()
    gains = []
    for _ in range(T):
        if theta > 0 and np.linalg.eigvalsh(np.linalg.inv(W) - theta * P).min() <= 0:
            return None, None
        Pt = P @ np.linalg.inv(np.eye(n) - theta * W @ P)
        K = -np.linalg.solve(R + B.T @ Pt @ B, B.T @ Pt @ A)
        gains.append(K)
        P = Q + A.T @ Pt @ A + A.T @ Pt @ B @ K
        P = 0.5 * (P + P.T)
    return gains[::-1], P


def entropic_risk(model: LinearModel, gains, x0, theta: float) -> float:
    """Exact R_θ(J) = (1/θ) log E exp(θJ) (E[J] at θ = 0) of the closed loop u_k = K_k x_k, from the
    Gaussian integral over the stacked noise w_0..w_{T-1} (independent of any Riccati recursion)."""
    A, B, W = model.A, model.B, model.Wm
    n, T = A.shape[0], len(gains)
    Phi = [np.eye(n)]                       # x_k = Phi_k x0 + Σ_j Gam_kj w_j
    Gam = [np.zeros((n, n * T))]
    for k, K in enumerate(gains):
        Acl = A + B @ K
        Phi.append(Acl @ Phi[-1])
        G = Acl @ Gam[-1]
        G[:, k * n:(k + 1) * n] += np.eye(n)
        Gam.append(G)
    P = np.zeros((n * T, n * T))
    b = np.zeros(n * T)
    c0 = 0.0
    for k in range(T + 1):
        Qk = model.Qf if k == T else model.Q + gains[k].T @ model.R @ gains[k]
        P += Gam[k].T @ Qk @ Gam[k]
        b += Gam[k].T @ Qk @ Phi[k] @ x0
        c0 += 0.5 * x0 @ Phi[k].T @ Qk @ Phi[k] @ x0
    Sigma = np.kron(np.eye(T), W)
    if theta == 0:
        return c0 + 0.5 * np.trace(Sigma @ P)
    M = np.linalg.inv(Sigma) - theta * P
    return c0 - 0.5 / theta * np.linalg.slogdet(np.eye(n * T) - theta * Sigma @ P)[1] + 0.5 * theta * b @ np.linalg.solve(M, b)
