"""Range-only tracking of moving targets (thesis §3.4.1; values of the authors' SACBP.jl code).

Robot position ``p`` (2,) m, single integrator ``p⁺ = p + u·dt``; velocity ``u`` in [−2, 2]² m/s.
Targets ``q`` (K, 2) m, independent Brownian motion ``q⁺ = q + N(0, Q·dt)``, Q = 0.1·I.
Measurement per target ``d_i = ‖p − q_i − v_i‖``, ``v_i ~ N(0, R(p, q_i))``, ``R = (r0 + r1·‖p − q‖)·I₂``
(code: r0 = 0.001, r1 = 0.01; ``noise="thesis"``: ``R = (0.01 + 0.001·‖p − q‖²)·I₂``).
Belief: one UKF per target on the augmented state [q; v] (λ = 2, weights 1/3 and 1/12), prediction
``Σ ← Σ + Q·dto`` with the mean unchanged, R evaluated at the predicted mean.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.filters import GaussianBelief, UKFParams, ukf_update_augmented

UKF = UKFParams(alpha=1.0, beta=0.0, kappa=2.0)  # λ = 2 on the 4-dimensional augmented state
TWO_PI_E = 2.0 * math.pi * math.e


@dataclass(frozen=True)
class TargetTrackingParams:
    num_targets: int = 20
    dto: float = 0.2                 # s, observation / control interval (one env step)
    dtc: float = 0.01                # s, control discretisation of the planners
    max_steps: int = 1000            # 200 s
    robot_start: tuple[float, float] = (12.0, 12.0)
    u_max: float = 2.0               # m/s, box [−u_max, u_max]²
    target_diffusion: float = 0.1    # Q = target_diffusion·I (m²/s)
    layout_seed: int = 1234          # initial target positions, fixed across episodes
    randomize_layout: bool = False   # draw the layout from the reset seed instead
    group_corners: tuple[tuple[float, float], ...] = ((0.0, 0.0), (20.0, 20.0))  # groups of U(corner + [0,10]²)
    group_width: float = 10.0
    noise: str = "code"              # "code": R = (0.001 + 0.01‖p−q‖) I; "thesis": (0.01 + 0.001‖p−q‖²) I
    prior_variance: float = 300.0    # prior Σ = prior_variance·I, mean 0
    control_cost: float = 0.1        # Cu = control_cost·I

    def __post_init__(self) -> None:
        if isinstance(self.group_corners, list):
            object.__setattr__(self, "group_corners", tuple(tuple(map(float, c)) for c in self.group_corners))
        if isinstance(self.robot_start, list):
            object.__setattr__(self, "robot_start", tuple(map(float, self.robot_start)))
        if self.noise not in ("code", "thesis"):
            raise ValueError(f"noise must be 'code' or 'thesis', got {self.noise!r}")
        if self.num_targets < 1 or self.max_steps < 1 or self.dto <= 0 or self.dtc <= 0:
            raise ValueError("num_targets and max_steps must be >= 1, dto and dtc > 0")
        if abs(self.dto / self.dtc - round(self.dto / self.dtc)) > 1e-9:
            raise ValueError("dto must be a multiple of dtc")

    def layout(self, rng: np.random.Generator) -> np.ndarray:
        """Initial target positions (K, 2): the targets split evenly into the groups (authors' order)."""
        groups = len(self.group_corners)
        sizes = [self.num_targets // groups + (g < self.num_targets % groups) for g in range(groups)]
        return np.concatenate([np.asarray(c) + self.group_width * rng.random((k, 2))
                               for c, k in zip(self.group_corners, sizes)])


def noise_variance(p, q, params: TargetTrackingParams, xp=jnp):
    """Variance r of each component of v (R = r·I₂) for robot p (2,) and target(s) q (..., 2)."""
    dist = xp.sqrt(xp.sum((p - q) ** 2, axis=-1))
    if params.noise == "code":
        return 0.001 + 0.01 * dist
    return 0.01 + 0.001 * dist**2


def measure(p, q, v, xp=jnp):
    """d = ‖p − q − v‖ for q, v (..., 2) -> (...)."""
    return xp.sqrt(xp.sum((p - q - v) ** 2, axis=-1))


def prior(params: TargetTrackingParams) -> GaussianBelief:
    """Prior belief over all targets: means (K, 2), covariances (K, 2, 2)."""
    K = params.num_targets
    return GaussianBelief(jnp.zeros((K, 2)), jnp.tile(params.prior_variance * jnp.eye(2), (K, 1, 1)))


def belief_predict(belief: GaussianBelief, params: TargetTrackingParams, dt: float | None = None) -> GaussianBelief:
    """Σ ← Σ + Q·dt (dt = dto by default); the mean is unchanged (Brownian targets)."""
    dt = params.dto if dt is None else dt
    return GaussianBelief(belief.mean, belief.cov + params.target_diffusion * dt * jnp.eye(2))


def belief_update(belief: GaussianBelief, p, y, params: TargetTrackingParams) -> GaussianBelief:
    """UKF update of every target with its range y (K,), the robot at p (2,)."""

    def one(mean, cov, y_i):
        R = lambda q: noise_variance(p, q, params) * jnp.eye(2)
        b = ukf_update_augmented(GaussianBelief(mean, cov), y_i[None], lambda q, v: measure(p, q, v)[None], R, UKF)
        return b.mean, b.cov

    mean, cov = jax.vmap(one)(belief.mean, belief.cov, y)
    return GaussianBelief(mean, cov)


def entropies(belief: GaussianBelief):
    """Differential entropy ½ log det(2πe Σ_i) of each target (K,)."""
    return 0.5 * jnp.linalg.slogdet(TWO_PI_E * belief.cov)[1]


def information_cost(belief: GaussianBelief):
    """h(b) = Σ_i sqrt(det(2πe Σ_i)) = Σ_i exp(entropy_i) (thesis eq. 3.78)."""
    return jnp.sum(jnp.exp(entropies(belief)))


def control_cost(u, params: TargetTrackingParams):
    """½ uᵀ Cu u (per second)."""
    return 0.5 * params.control_cost * jnp.sum(u**2, axis=-1)


def belief_reward(belief, next_belief, u, params: TargetTrackingParams):
    """−(½uᵀCu u·dto + h(b⁺) − h(b))."""
    return -(control_cost(u, params) * params.dto + information_cost(next_belief) - information_cost(belief))


@dataclass(frozen=True)
class TargetTrackingModel:
    """What planners know: robot dynamics, the targets' motion model, the sensor model and the UKF."""

    params: TargetTrackingParams = field(default_factory=TargetTrackingParams)

    @property
    def num_targets(self) -> int:
        return self.params.num_targets

    @property
    def action_low(self) -> np.ndarray:
        return np.full(2, -self.params.u_max, np.float32)

    @property
    def action_high(self) -> np.ndarray:
        return np.full(2, self.params.u_max, np.float32)

    @property
    def control_cost_diag(self) -> jnp.ndarray:
        """Diagonal of Cu, (2,)."""
        return jnp.full(2, self.params.control_cost)

    def replace(self, **changes) -> TargetTrackingModel:
        return TargetTrackingModel(dataclasses.replace(self.params, **changes))

    def split_belief_observation(self, observation) -> tuple[np.ndarray, GaussianBelief, float]:
        """Belief-env observation (2 + 5K + 1,) -> robot position (2,), belief, time (s)."""
        obs = np.asarray(observation, np.float32)
        K = self.num_targets
        if obs.shape != (2 + 5 * K + 1,):
            raise ValueError(f"belief observation must have shape {(2 + 5 * K + 1,)}, got {obs.shape}")
        per = obs[2:2 + 5 * K].reshape(K, 5)
        cov = np.stack([np.stack([per[:, 2], per[:, 3]], -1), np.stack([per[:, 3], per[:, 4]], -1)], -2)
        return obs[:2], GaussianBelief(jnp.asarray(per[:, :2]), jnp.asarray(cov)), float(obs[-1])

    def belief_predict(self, belief: GaussianBelief) -> GaussianBelief:
        return belief_predict(belief, self.params)

    def belief_update(self, belief: GaussianBelief, p, y) -> GaussianBelief:
        return belief_update(belief, p, y, self.params)

    def sample_observation(self, predicted: GaussianBelief, p, z):
        """Ranges the planner imagines: y = ‖p − μ − w‖, w ~ N(0, Σ_pred + R(p, μ)); z (K, 2) ~ N(0, I)."""
        S = predicted.cov + noise_variance(p, predicted.mean, self.params)[:, None, None] * jnp.eye(2)
        w = jnp.einsum("kij,kj->ki", jnp.linalg.cholesky(S), z)
        return measure(p, predicted.mean, w)

    def terminal_cost(self, belief: GaussianBelief):
        return information_cost(belief)
