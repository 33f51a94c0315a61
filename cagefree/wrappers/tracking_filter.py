"""The range-only tracking filter: one UKF per target (``cagefree.models.target_tracking``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from cagefree.filters import GaussianBelief
from cagefree.models import target_tracking as tt


class TrackingFilter:
    """Belief = per-target Gaussians; observation = (p, then per target mean (2) and Σ11, Σ12, Σ22, then t).

    One jitted call per env step: predict (Σ += Q·dto), UKF update with the measured ranges, the belief-space
    reward −(½uᵀCu u·dto + h(b⁺) − h(b)) and ``worst_entropy`` = max_i ½ log det(2πe Σ_i).
    """

    def __init__(self, model: tt.TargetTrackingModel):
        self.model = model
        p = model.params
        K = p.num_targets
        n = 2 + 5 * K + 1
        high = np.full(n, np.inf, np.float32)
        high[-1] = p.max_steps * p.dto
        low = -np.full(n, np.inf, np.float32)
        low[-1] = 0.0
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        params = p

        def flatten(belief, robot, t):
            per_target = jnp.concatenate([belief.mean, belief.cov[:, 0, :2], belief.cov[:, 1, 1:2]], axis=1)
            return jnp.concatenate([robot, per_target.ravel(), t[None]])

        def step(belief, u, robot, ranges, t):
            nxt = tt.belief_update(tt.belief_predict(belief, params), robot, ranges, params)
            return (nxt, flatten(nxt, robot, t), tt.belief_reward(belief, nxt, u, params),
                    jnp.max(tt.entropies(nxt)))

        self._step = jax.jit(step)
        self._flatten = jax.jit(flatten)

    def initial(self, observation):
        """The prior (no measurement at t = 0)."""
        obs = np.asarray(observation, np.float32)
        belief = tt.prior(self.model.params)
        flat = np.asarray(self._flatten(belief, obs[:2], obs[-1]))
        return belief, flat, {"worst_entropy": float(jnp.max(tt.entropies(belief)))}

    def step(self, belief: GaussianBelief, action, observation):
        K = self.model.params.num_targets
        obs = np.asarray(observation, np.float32)
        nxt, flat, reward, worst = self._step(belief, np.asarray(action, np.float32), obs[:2], obs[2:2 + K], obs[-1])
        return nxt, np.asarray(flat), float(reward), {"worst_entropy": float(worst)}
