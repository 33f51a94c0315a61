"""Range-only tracking of moving targets (thesis §3.4.1; values of the authors' SACBP.jl code).

Robot position ``p`` (2,) m, single integrator ``p⁺ = p + u·dt`` (``robot_motion``); velocity ``u`` in
[−2, 2]² m/s. Targets ``q`` (K, 2) m, independent Brownian motion ``q⁺ = q + N(0, Q·dt)``, Q = 0.1·I.
Measurement per target ``d_i = ‖p − q_i − v_i‖``, ``v_i ~ N(0, R(p, q_i))``, ``R = (r0 + r1·‖p − q‖)·I₂``
(code: r0 = 0.001, r1 = 0.01; ``noise="thesis"``: ``R = (0.01 + 0.001·‖p − q‖²)·I₂``).
Belief: one UKF per target on the augmented state [q; v] (λ = 2, weights 1/3 and 1/12), prediction
``Σ ← Σ + Q·dt`` with the mean unchanged, R evaluated at the predicted mean (``TrackingFilter``).
Belief-space reward per step: −(½uᵀCu u·dt + h(b⁺) − h(b)), h(b) = Σ_i sqrt(det(2πe Σ_i)) (``belief_reward``).
For ergodic exploration the model also gives the expected-information map of the range sensor under the
belief (``information_density``, derived there) over a rectangular workspace (``exploration_domain``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import block_diag

from cagefree.config import Validated, param, whole_ratio
from cagefree.filters import GaussianBelief, UKFParams, flat_size, flatten, ukf_update_augmented, unflatten
from cagefree.jax_setup import shared_jit

UKF = UKFParams(alpha=1.0, beta=0.0, kappa=2.0)  # λ = 2 on the 4-dimensional augmented state
TWO_PI_E = 2.0 * math.pi * math.e
PER_TARGET = flat_size(2)  # mean (2) and Σ11, Σ12, Σ22 in the belief observation
TLQG_ROBOT_WEIGHT = 10.0  # T-LQG's LQR tracking weight on the robot position (authors' Cs = diag(10, 10, 0, …))


@dataclass(frozen=True)
class TargetTrackingParams(Validated):
    renamed = {"dto": "dt"}  # old config key -> new one (merge_config names it)

    # Ranges: positions within ±1e4 m, 1 to 10_000 sub-steps dtc per env step, episodes <= 1e6 steps.
    num_targets: int = param(20, ge=1, le=1000)
    dt: float = param(0.2, gt=0, le=10)          # s, observation / control interval (one env step)
    dtc: float = param(0.01, gt=0, le=10)        # s, control discretisation of the planners
    max_steps: int = param(1000, ge=1, le=10**6)  # 200 s
    robot_start: tuple[float, float] = param((12.0, 12.0), ge=-1e4, le=1e4)  # m
    u_max: float = param(2.0, gt=0, le=1e3)      # m/s, box [−u_max, u_max]²
    target_diffusion: float = param(0.1, ge=0, le=1e4)  # Q = target_diffusion·I (m²/s)
    layout_seed: int = param(1234, ge=0, le=2**63 - 1)  # initial target positions, fixed across episodes
    randomize_layout: bool = False              # draw the layout from the reset seed instead
    group_corners: tuple[tuple[float, float], ...] = param(((0.0, 0.0), (20.0, 20.0)), ge=-1e4, le=1e4,
                                                           max_length=1000)  # m, groups of U(corner + [0,w]²)
    group_width: float = param(10.0, gt=0, le=1e4)  # m
    noise: str = param("code", choices=("code", "thesis"))  # sensor noise law, see the module docstring
    prior_variance: float = param(300.0, ge=1e-6, le=1e6)   # m², prior Σ = prior_variance·I, mean 0
    control_cost: float = param(0.1, gt=0, le=1e6)   # Cu = control_cost·I

    def check(self) -> None:
        whole_ratio(self, "dt", "dtc", 1, 10_000, " (control sub-steps per env step)")
        if not self.group_corners:
            raise ValueError("group_corners must name at least one group corner")

    def layout(self, rng: np.random.Generator) -> np.ndarray:
        """Initial target positions (K, 2): the targets split evenly into the groups (authors' order)."""
        return self.layout_from_unit(rng.random((self.num_targets, 2)), np)

    def layout_from_unit(self, unit, xp: Any = jnp):
        """Initial target positions (K, 2) m from uniforms ``unit`` (K, 2) in [0, 1): target k at its group's
        corner + group_width·unit_k, the targets split evenly into the groups in order."""
        groups = len(self.group_corners)
        sizes = [self.num_targets // groups + (g < self.num_targets % groups) for g in range(groups)]
        corners = np.repeat(np.asarray(self.group_corners, np.float64), sizes, axis=0)
        return xp.asarray(corners, unit.dtype) + self.group_width * unit


def robot_motion(p, u, dt):
    """The robot after holding velocity u for dt seconds (any array namespace)."""
    return p + u * dt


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


def belief_predict(belief: GaussianBelief, params: TargetTrackingParams) -> GaussianBelief:
    """Σ ← Σ + Q·dt; the mean is unchanged (Brownian targets)."""
    return GaussianBelief(belief.mean, belief.cov + params.target_diffusion * params.dt * jnp.eye(2))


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


def control_cost(u, params: TargetTrackingParams, xp: Any = jnp):
    """½ uᵀ Cu u (per second)."""
    return 0.5 * params.control_cost * xp.sum(u**2, axis=-1)


def belief_reward(belief, next_belief, u, params: TargetTrackingParams):
    """The belief-space reward of one step: −(½uᵀCu u·dt + h(b⁺) − h(b))."""
    return -(control_cost(u, params) * params.dt + information_cost(next_belief) - information_cost(belief))


def exploration_domain(params: TargetTrackingParams) -> tuple[np.ndarray, np.ndarray]:
    """The rectangle (low (2,), high (2,)) m an ergodic planner covers: the bounding box of the target groups'
    spawn squares and the robot's start, widened on every side by the targets' 1-σ Brownian displacement over
    an episode, sqrt(target_diffusion · max_steps · dt) (4.47 m by default: [−4.47, 34.47]²)."""
    corners = np.asarray(params.group_corners, np.float64)
    points = np.concatenate([corners, corners + params.group_width, np.asarray(params.robot_start)[None]])
    margin = math.sqrt(params.target_diffusion * params.max_steps * params.dt)
    return points.min(axis=0) - margin, points.max(axis=0) + margin


def information_density(belief: GaussianBelief, points, params: TargetTrackingParams):
    """Expected information (nats): the entropy reduction of the belief by the range measurements taken with
    the robot at each of ``points`` (P, 2), summed over the targets -> (P,). The target map of ergodic
    exploration.

    Derivation. A target at q, the robot at x: d = ‖x − q − v‖, v ~ N(0, r·I₂), r = r(x, q) the sensor's noise
    variance (``noise_variance``). To first order in v, d ≈ ‖x − q‖ − êᵀv with ê = (x − q)/‖x − q‖, so
    d | q ≈ N(‖x − q‖, r), whose Fisher information about q is

        I_F = ∇_q‖x − q‖ ∇_q‖x − q‖ᵀ / r + ½ ∇_q r ∇_q rᵀ / r² = êêᵀ (1/r + ½ r'²/r²)   (r' = dr/d‖x − q‖),

    rank one along the line of sight. For a Gaussian belief N(μ, S) and a linear-Gaussian sensor with Fisher
    information I_F = HᵀH/R the posterior covariance is (S⁻¹ + I_F)⁻¹ and the entropy drops by (matrix
    determinant lemma) ΔH = ½ log det(I + S I_F) = ½ log(1 + H S Hᵀ / R), the mutual information of the
    measurement and the target (D-optimal design: the log-volume of the error ellipse removed).

    Which H and R: the filter's. The belief is updated by the UKF (``belief_update``), which linearises the
    range statistically over its sigma points and evaluates R at the predicted mean, and whose covariance
    update does not depend on the measured value, so its entropy drop for a range at x is known before
    measuring: with S = Σ + Q·dt (the covariance the next update sees), C the sigma-point cross-covariance
    of q and d, σ² the range's sigma-point variance, H = CᵀS⁻¹ and R = σ² − H S Hᵀ (the part of the range's
    spread that the target's position does not explain),

        ΔH(x) = ½ log det S − ½ log det(S − C Cᵀ/σ²) = ½ log(1 + H S Hᵀ / R).

    Where the range is nearly linear over the belief (x far from μ compared with the belief's spread) this
    is the Fisher information above at q = μ, without the variance term (the filter's R does not depend on q),
    ΔH ≈ ½ log(1 + êᵀSê / r(x, μ)): largest near the target and where the line of sight is along the belief's
    major axis. Near the mean of a wide belief it goes to 0, as the filter gains nothing there (its sigma
    points' ranges are symmetric about the mean), whereas the Fisher information at a single q would promise
    the most; measured: with that pointwise map the planner parked the robot on the prior mean of the widest
    target and its entropy stayed at 8.41.

    In closed form on the UKF's augmented sigma points (n = 4, c² = n + λ, weights w₀ and w = 1/(2c²); the
    target points μ ± c·l_j, l_j the columns of chol(S), and the noise points v = ±c·√r·e_j), with
    a_j = d(μ + c l_j) − d(μ − c l_j): H S Hᵀ = (w/2)·Σ_j a_j², and R is σ² without those terms (the mean-
    range offsets of the target pairs, the noise points and the centre), so no difference of nearly equal
    numbers is formed. The targets are independent and so are their ranges' noises, so the information of
    all ranges at x is the sum over the targets. ``tests/test_ergodic.py`` checks it against the filter's
    own covariance update.
    """
    S = belief.cov + params.target_diffusion * params.dt * jnp.eye(2)             # (K, 2, 2)
    n = 4                                                                          # augmented [q; v]
    lam = UKF.alpha**2 * (n + UKF.kappa) - n
    c = math.sqrt(n + lam)
    w = 0.5 / (n + lam)
    wc0 = lam / (n + lam) + 1 - UKF.alpha**2 + UKF.beta
    points = jnp.asarray(points, S.dtype)
    cols = c * jnp.swapaxes(jnp.linalg.cholesky(S), -1, -2)                        # (K, 2, 2): row j = c·l_j
    rel = points[None, :, :] - belief.mean[:, None, :]                             # (K, P, 2) x − μ
    d0 = jnp.sqrt(jnp.sum(rel**2, axis=-1))                                        # (K, P)
    plus = jnp.sqrt(jnp.sum((rel[:, :, None] - cols[:, None]) ** 2, axis=-1))      # (K, P, 2) d(μ + c l_j)
    minus = jnp.sqrt(jnp.sum((rel[:, :, None] + cols[:, None]) ** 2, axis=-1))
    r = noise_variance(points[None], belief.mean[:, None], params)                 # (K, P) R at the mean
    noise = c * jnp.sqrt(r)[..., None, None] * jnp.eye(2)                          # (K, P, 2, 2): v = ±c√r e_j
    v_plus = jnp.sqrt(jnp.sum((rel[:, :, None] - noise) ** 2, axis=-1))            # (K, P, 2)
    v_minus = jnp.sqrt(jnp.sum((rel[:, :, None] + noise) ** 2, axis=-1))
    mean = (1 - 2 * n * w) * d0 + w * jnp.sum(plus + minus + v_plus + v_minus, axis=-1)
    a = plus - minus
    offsets = 0.5 * (plus + minus) - mean[..., None]
    explained = 0.5 * w * jnp.sum(a**2, axis=-1)                                   # H S Hᵀ
    residual = (wc0 * (d0 - mean) ** 2 + 2 * w * jnp.sum(offsets**2, axis=-1)
                + w * jnp.sum((v_plus - mean[..., None]) ** 2 + (v_minus - mean[..., None]) ** 2, axis=-1))
    return jnp.sum(0.5 * jnp.log1p(explained / jnp.maximum(residual, 1e-30)), axis=0)


def belief_observation(p, belief: GaussianBelief, t, params: TargetTrackingParams):
    """The belief env's observation (2 + 5K + 1,) float32: p, per target ``flatten`` (mean, Σ11, Σ12, Σ22), t."""
    return jnp.concatenate([jnp.asarray(p, jnp.float32), flatten(belief).ravel().astype(jnp.float32),
                            jnp.asarray(t, jnp.float32)[None]])


@dataclass(frozen=True)
class TargetTrackingModel:
    """What planners know (a ``cagefree.protocols.BeliefModel``): the robot's motion, the targets' motion
    model, the sensor model, the UKF and the information cost."""

    params: TargetTrackingParams = field(default_factory=TargetTrackingParams)

    @property
    def num_targets(self) -> int:
        return self.params.num_targets

    @property
    def dt(self) -> float:
        return self.params.dt

    @property
    def dtc(self) -> float:
        return self.params.dtc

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

    @property
    def observation_noise_shape(self) -> tuple[int, int]:
        return (self.num_targets, 2)

    @property
    def observation_size(self) -> int:
        return 2 + PER_TARGET * self.num_targets + 1

    def split_belief_observation(self, observation) -> tuple[np.ndarray, GaussianBelief, float]:
        """Belief-env observation (2 + 5K + 1,) -> robot position (2,), belief, time (s)."""
        obs = np.asarray(observation, np.float32)
        if obs.shape != (self.observation_size,):
            raise ValueError(f"belief observation must have shape {(self.observation_size,)}, got {obs.shape}")
        belief = unflatten(obs[2:-1].reshape(self.num_targets, PER_TARGET), 2)
        return obs[:2], belief, float(obs[-1])

    def belief_flow(self, p, belief: GaussianBelief, u):
        """One dtc cell: the robot moves with velocity u, the targets' covariances grow by Q·dtc."""
        q = self.params.target_diffusion * self.dtc * jnp.eye(2)
        return robot_motion(p, u, self.dtc), GaussianBelief(belief.mean, belief.cov + q)

    def belief_update(self, belief: GaussianBelief, p, y) -> GaussianBelief:
        return belief_update(belief, p, y, self.params)

    def sample_observation(self, predicted: GaussianBelief, p, z):
        """Ranges the planner imagines: y = ‖p − μ − w‖, w ~ N(0, Σ_pred + R(p, μ)); z (K, 2) ~ N(0, I)."""
        S = predicted.cov + noise_variance(p, predicted.mean, self.params)[:, None, None] * jnp.eye(2)
        w = jnp.einsum("kij,kj->ki", jnp.linalg.cholesky(S), z)
        return measure(p, predicted.mean, w)

    def running_cost(self, p, belief: GaussianBelief, u):
        """½uᵀCu u per second (the information part is terminal)."""
        return control_cost(u, self.params)

    def terminal_cost(self, belief: GaussianBelief):
        """The information cost h(b)."""
        return information_cost(belief)

    # -- ergodic exploration (cagefree.protocols.ErgodicModel) ------------------------------------------
    @property
    def domain_low(self) -> np.ndarray:
        """Lower corner (2,) m of the workspace an ergodic planner covers (``exploration_domain``)."""
        return exploration_domain(self.params)[0].astype(np.float32)

    @property
    def domain_high(self) -> np.ndarray:
        return exploration_domain(self.params)[1].astype(np.float32)

    def robot_step(self, p, u):
        """The robot after holding velocity u for one env step dt."""
        return robot_motion(p, u, self.dt)

    def robot_position(self, p):
        """The robot's position in the workspace: p itself."""
        return p

    def information_density(self, p, belief: GaussianBelief, points):
        """Expected information of a range measurement at each point (P, 2) under the belief, summed over the
        targets (``information_density``; it does not depend on the robot's current position p)."""
        return information_density(belief, points, self.params)

    def belief_transition(self, p, belief: GaussianBelief, u, z):
        """Generative belief-MDP step: hold u for dt, one UKF update with the range sampled from z (K, 2)."""
        p_next = robot_motion(p, u, self.dt)
        predicted = belief_predict(belief, self.params)
        b_next = self.belief_update(predicted, p_next, self.sample_observation(predicted, p_next, z))
        return p_next, b_next, belief_reward(belief, b_next, u, self.params)

    # -- T-LQG (a ``cagefree.protocols.TLQGModel``): the joint state x = (p, q_1, …, q_K) (2 + 2K,), the robot
    # exactly known (zero variance), as the authors' T-LQG (``reference_code_facts.md`` §1.6).
    @property
    def tlqg_blocks(self) -> tuple[tuple[int, int], ...]:
        """One Gaussian block per target: x[2 + 2k : 4 + 2k]."""
        return tuple((2 + 2 * k, 4 + 2 * k) for k in range(self.num_targets))

    @property
    def tlqg_lqr_state_cost(self) -> jnp.ndarray:
        """Cs = diag(10, 10, 0, …, 0): the LQR tracks the planned robot path only."""
        return jnp.concatenate([jnp.full(2, TLQG_ROBOT_WEIGHT), jnp.zeros(2 * self.num_targets)])

    @property
    def tlqg_process_noise(self) -> jnp.ndarray:
        """Q per second: target_diffusion·I on every target, 0 on the robot."""
        return jnp.diag(jnp.concatenate([jnp.zeros(2), jnp.full(2 * self.num_targets, self.params.target_diffusion)]))

    def tlqg_joint(self, p, belief: GaussianBelief):
        """(p, target means) (2 + 2K,) and blockdiag(0₂, Σ_1, …, Σ_K)."""
        mean = jnp.concatenate([jnp.asarray(p), belief.mean.reshape(-1)])
        return mean, block_diag(jnp.zeros((2, 2), mean.dtype), *belief.cov)

    def tlqg_step(self, x, u):
        """The robot holds velocity u for dt; the targets' means stay."""
        return jnp.concatenate([robot_motion(x[:2], u, self.dt), x[2:]])

    def tlqg_observe(self, x, u, v):
        """Ranges ‖p − q_i − v_i‖ (K,) with the noise v (2K,) inside the norm."""
        return measure(x[:2], x[2:].reshape(-1, 2), v.reshape(-1, 2))

    def tlqg_observation_noise(self, x, u):
        """R = diag(r_1, r_1, …, r_K, r_K) (2K, 2K), r_i = ``noise_variance`` of target i."""
        return jnp.diag(jnp.repeat(noise_variance(x[:2], x[2:].reshape(-1, 2), self.params), 2))

    def tlqg_stage_cost(self, x, P, u):
        """½uᵀCu u per second."""
        return control_cost(u, self.params)

    def tlqg_terminal_cost(self, x, P):
        """The information cost h of the targets' blocks of P."""
        covs = jnp.stack([P[a:b, a:b] for a, b in self.tlqg_blocks])
        return information_cost(GaussianBelief(x[2:].reshape(-1, 2), covs))


@dataclass(frozen=True)
class TrackingFilter:
    """The ``cagefree.protocols.BeliefFilter`` of ``RangeOnlyTracking-v0``: one UKF per target, prior at
    t = 0 (no measurement yet), metric ``worst_entropy`` = max_i ½ log det(2πe Σ_i). Raw observation:
    (p (2,), ranges (K,), t)."""

    model: TargetTrackingModel

    @property
    def observation_low(self) -> np.ndarray:
        low = np.full(self.model.observation_size, -np.inf, np.float32)
        low[-1] = 0.0
        return low

    @property
    def observation_high(self) -> np.ndarray:
        high = np.full(self.model.observation_size, np.inf, np.float32)
        high[-1] = self.model.params.max_steps * self.model.dt
        return high

    def functional_initial(self, observation):
        """Raw observation (2 + K + 1,) -> prior belief, its flat observation (2 + 5K + 1,) float32 and the
        metrics (pure JAX)."""
        obs = jnp.asarray(observation, jnp.float32)
        belief = prior(self.model.params)
        return (belief, belief_observation(obs[:2], belief, obs[-1], self.model.params),
                {"worst_entropy": jnp.max(entropies(belief))})

    def functional_step(self, belief: GaussianBelief, action, observation):
        """One env step of the filter (pure JAX): predict, update with the measured ranges; -> belief, flat
        observation (2 + 5K + 1,) float32, belief-space reward, metrics. ``action`` (2,) m/s is taken as
        float32, as ``BeliefWrapper`` hands it over."""
        params = self.model.params
        obs = jnp.asarray(observation, jnp.float32)
        K = self.model.num_targets
        p, ranges, t = obs[:2], obs[2:2 + K], obs[-1]
        nxt = belief_update(belief_predict(belief, params), p, ranges, params)
        reward = belief_reward(belief, nxt, jnp.asarray(action, jnp.float32), params)
        return nxt, belief_observation(p, nxt, t, params), reward, {"worst_entropy": jnp.max(entropies(nxt))}

    def initial(self, observation):
        belief, flat, metrics = shared_jit(TrackingFilter.functional_initial, self)(
            np.asarray(observation, np.float32))
        return belief, np.asarray(flat), {k: float(v) for k, v in metrics.items()}

    def step(self, belief: GaussianBelief, action, observation):
        nxt, flat, reward, metrics = shared_jit(TrackingFilter.functional_step, self)(
            belief, np.asarray(action, np.float32), np.asarray(observation, np.float32))
        return nxt, np.asarray(flat), float(reward), {k: float(v) for k, v in metrics.items()}


def make_filter(model: TargetTrackingModel) -> TrackingFilter:
    """The filter ``BeliefWrapper`` uses for this scenario (named in the belief id's registration)."""
    return TrackingFilter(model)
