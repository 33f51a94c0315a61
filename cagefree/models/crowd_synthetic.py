"""A synthetic pedestrian crowd (social-force model) for the crowd-navigation env's "synthetic" scene.

Pedestrians walk across the square ``[-w, w]²`` (``w = half_width``): each is spawned ``margin`` outside a
random point of one side at a random entry time and walks to a random point ``margin`` outside another side
(the opposite side with probability ``opposite_probability``, else an adjacent one), so most paths cross the
centre, where the env's robot passes from (0, -5) to (0, 5). They ignore the robot ("invisible robot") and
interact among themselves with the simple social-force model of Helbing & Molnár (1995), per pedestrian ``i``

    dv_i/dt = (v0_i·e_i − v_i)/τ + Σ_j A·exp((r_ij − d_ij)/B)·n_ij·w_ij,   |v_i| ≤ max_speed_factor·v0_i,

with ``e_i`` the unit vector to its goal, ``d_ij`` the distance, ``n_ij`` the unit vector from j to i,
``r_ij = 2·radius`` and the field-of-view weight ``w_ij = λ + (1 − λ)(1 + cos φ_ij)/2`` (``φ_ij`` between
``e_i`` and the direction to j; ``λ = anisotropy``, 1 is isotropic). Semi-implicit Euler steps of ``sim_dt``.

Entry times are uniform over ``[t_first − warm_up, t_last]`` (``t_first = −history·dt``, ``t_last =
steps·dt``) so the crowd is in a steady state at the first sample. A pedestrian is present (finite) from when
it is first inside the square until it first leaves it again, absent (NaN) otherwise; it never re-enters.

Measured with the defaults (``num_pedestrians = 36``, ``steps = 25``, ``dt = 0.4``, ``history = 7``,
20 seeds): pedestrians present at once mean 12.9, min 5, max 21 over all samples (per-seed means 8.8 to
18.5); median speed 1.12 m/s; 0.044 % of the present pair-times are closer than 0.4 m and 3.6 % of the
samples have such a pair (0.36 % and 22 % with ``repulsion = 0``); about 6 of the 36 columns are NaN
throughout. The density scales with the entry rate ``num_pedestrians / (warm_up + (history + steps)·dt)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param


@dataclass(frozen=True)
class SyntheticCrowdParams(Validated):
    """Crowd and social-force settings (SI units)."""

    # Ranges keep a crowd bounded in time (<= 1e3 s warm-up in steps >= 0.01 s) and the social force finite
    # (exp((2·radius − d)/B) <= exp(100) by the radius / repulsion_range rule of ``check``).
    num_pedestrians: int = param(36, ge=0, le=10_000)   # total simulated, entering at random times
    half_width: float = param(6.0, gt=0, le=1e3)        # m, the square is [-w, w]²
    speed_mean: float = param(1.2, gt=0, le=20)         # m/s, desired speed ~ N(mean, std) clipped to speed_clip
    speed_std: float = param(0.2, ge=0, le=20)
    speed_clip: tuple[float, float] = param((0.5, 2.0), gt=0, le=20)   # m/s
    opposite_probability: float = param(0.6, ge=0, le=1)        # exit on the opposite side, else adjacent
    side_fraction: float = param(0.9, gt=0, le=1)       # entry/exit points uniform on the central part of a side
    margin: float = param(1.0, gt=0, le=100)            # m, spawn/goal distance outside the square
    goal_tolerance: float = param(0.5, gt=0, le=100)    # m, a pedestrian this close to its goal is removed
    warm_up: float = param(12.0, ge=0, le=1e3)          # s, simulated before the first sample
    relaxation_time: float = param(0.5, ge=0.01, le=1e3)  # s, τ
    repulsion: float = param(2.0, ge=0, le=1e3)         # m/s², A
    repulsion_range: float = param(0.3, ge=0.01, le=10)  # m, B
    radius: float = param(0.3, gt=0, le=10)             # m, each pedestrian
    anisotropy: float = param(0.5, ge=0, le=1)          # λ, weight of interactions from behind (1: isotropic)
    max_speed_factor: float = param(1.3, ge=1, le=10)   # speed cap / desired speed
    sim_dt: float = param(0.1, ge=0.01, le=1)           # s, integration step

    def check(self) -> None:
        lo, hi = self.speed_clip
        if lo > hi:
            raise ValueError(f"speed_clip {self.speed_clip} must be (low, high) with low <= high")
        if self.goal_tolerance >= self.margin:
            raise ValueError(f"goal_tolerance={self.goal_tolerance} must be below margin={self.margin} "
                             f"(pedestrians must leave the square before they are removed)")
        if 2 * self.radius / self.repulsion_range > 100:
            raise ValueError(f"2·radius={2 * self.radius} / repulsion_range={self.repulsion_range} exceeds 100: the "
                             f"social force A·exp((2·radius − d)/B) would overflow")


def _side_points(side, along, distance: float, xp: Any = np):
    """Points at ``distance`` from the centre beyond side ``side`` (0 bottom, 1 right, 2 top, 3 left) at
    coordinate ``along`` (m) along it; shapes (P,), (P,) -> (P, 2) in m."""
    normal = xp.stack([(side == 1) * 1.0 - (side == 3), (side == 2) * 1.0 - (side == 0)], axis=-1)  # outward
    tangent = xp.stack([-normal[:, 1], normal[:, 0]], axis=-1)
    return distance * normal + along[:, None] * tangent


def _sample_pedestrians(rng: np.random.Generator, p: SyntheticCrowdParams, t_start: float, t_end: float
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Spawn points and goals (P, 2) m, desired speeds (P,) m/s and entry times (P,) s, sorted by entry time
    (NumPy draws: the Gymnasium env's stream)."""
    n, w = p.num_pedestrians, p.half_width
    entry_side = rng.integers(0, 4, n)
    adjacent = rng.choice([1, 3], n)
    exit_side = (entry_side + np.where(rng.random(n) < p.opposite_probability, 2, adjacent)) % 4
    half = p.side_fraction * w
    start = _side_points(entry_side, rng.uniform(-half, half, n), w + p.margin)
    goal = _side_points(exit_side, rng.uniform(-half, half, n), w + p.margin)
    speed = np.clip(rng.normal(p.speed_mean, p.speed_std, n), *p.speed_clip)
    t_enter = rng.uniform(t_start, t_end, n)
    order = np.argsort(t_enter, kind="stable")
    return start[order], goal[order], speed[order], t_enter[order]


def sample_pedestrians(key: jax.Array, p: SyntheticCrowdParams, t_start: float, t_end: float
                       ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """``_sample_pedestrians`` drawn from a JAX key (the same distribution, another stream)."""
    n, w = p.num_pedestrians, p.half_width
    ks = jax.random.split(key, 7)
    entry_side = jax.random.randint(ks[0], (n,), 0, 4)
    adjacent = jnp.where(jax.random.bernoulli(ks[1], 0.5, (n,)), 3, 1)
    exit_side = (entry_side + jnp.where(jax.random.uniform(ks[2], (n,)) < p.opposite_probability, 2, adjacent)) % 4
    half = p.side_fraction * w
    start = _side_points(entry_side, jax.random.uniform(ks[3], (n,), minval=-half, maxval=half), w + p.margin, jnp)
    goal = _side_points(exit_side, jax.random.uniform(ks[4], (n,), minval=-half, maxval=half), w + p.margin, jnp)
    speed = jnp.clip(p.speed_mean + p.speed_std * jax.random.normal(ks[5], (n,)), *p.speed_clip)
    t_enter = jax.random.uniform(ks[6], (n,), minval=t_start, maxval=t_end)
    order = jnp.argsort(t_enter, stable=True)
    return start[order], goal[order], speed[order], t_enter[order]


def social_force_step(pos, vel, active, spawned, t, start, goal, speed, t_enter, h: float,
                      p: SyntheticCrowdParams, xp: Any = jnp):
    """One step of ``h`` s at time ``t``: spawn the pedestrians whose entry time has come (walking at their
    desired speed to their goal), then move the active ones by the social force (semi-implicit Euler, speed
    capped) and remove those within ``goal_tolerance`` of their goal.

    ``pos``, ``vel``, ``start``, ``goal`` (P, 2) m, m/s; ``active``, ``spawned`` (P,) bool; ``speed`` (P,) m/s;
    ``t_enter`` (P,) s. Returns ``(pos, vel, active, spawned)`` after the step and the positions at ``t``
    after spawning (P, 2), NaN where not active (what a sample at ``t`` records)."""
    new = (t_enter <= t) & ~spawned
    d = goal - start
    vel = xp.where(new[:, None], speed[:, None] * d / xp.sqrt((d * d).sum(axis=-1, keepdims=True)), vel)
    active, spawned = active | new, spawned | new
    recorded = xp.where(active[:, None], pos, np.nan)
    to_goal = goal - pos
    dist_goal = xp.sqrt((to_goal * to_goal).sum(axis=-1))
    e = to_goal / xp.maximum(dist_goal, 1e-9)[:, None]
    acc = (speed[:, None] * e - vel) / p.relaxation_time
    n = pos.shape[0]
    if p.repulsion > 0 and n > 1:
        diff = pos[:, None] - pos[None, :]                   # (P, P, 2), from j to i
        pair = active[:, None] & active[None, :] & ~np.eye(n, dtype=bool)
        dist = xp.where(pair, xp.sqrt((diff * diff).sum(axis=-1)), 1.0)
        n_ij = diff / dist[..., None]
        mag = xp.where(pair, p.repulsion * xp.exp((2 * p.radius - dist) / p.repulsion_range), 0.0)
        if p.anisotropy < 1:
            cos_phi = -(n_ij * e[:, None]).sum(axis=-1)
            mag = mag * (p.anisotropy + (1 - p.anisotropy) * 0.5 * (1 + cos_phi))
        acc = acc + (mag[..., None] * n_ij).sum(axis=1)
    v = vel + h * acc
    v = v * xp.minimum(1.0, p.max_speed_factor * speed / xp.maximum(xp.sqrt((v * v).sum(axis=-1)), 1e-9))[:, None]
    vel = xp.where(active[:, None], v, vel)
    pos = xp.where(active[:, None], pos + h * v, pos)
    return (pos, vel, active & ~(dist_goal < p.goal_tolerance), spawned), recorded


def _simulate(start, goal, speed, t_enter, t0: float, h: float, n_warm: int, n_rec: int, every: int,
              p: SyntheticCrowdParams, xp: Any = np):
    """Integrate ``social_force_step`` from ``t0`` in steps ``h``; record after ``n_warm`` steps, every
    ``every`` steps, ``n_rec`` samples. ``start``, ``goal`` (P, 2) m, ``speed`` (P,) m/s, ``t_enter`` (P,) s
    sorted. Returns (n_rec, P, 2) positions in m, NaN where a pedestrian is not (yet or any more) simulated.
    ``xp = np``: a Python loop; ``jnp``: one ``lax.scan``."""
    n = speed.shape[0]
    carry = (xp.array(start), xp.zeros((n, 2), start.dtype), xp.zeros(n, bool), xp.zeros(n, bool))
    total = n_warm + (n_rec - 1) * every + 1
    if xp is np:  # the same step on the pedestrians that are or become active (the others do not interact)
        out = np.full((n_rec, n, 2), np.nan)
        pos, vel, active, spawned = carry
        for step in range(total):
            t = t0 + step * h
            idx = np.flatnonzero(active | ((t_enter <= t) & ~spawned))
            (pos[idx], vel[idx], active[idx], spawned[idx]), recorded = social_force_step(
                pos[idx], vel[idx], active[idx], spawned[idx], t, start[idx], goal[idx], speed[idx], t_enter[idx],
                h, p, np)
            k, rem = divmod(step - n_warm, every)
            if k >= 0 and rem == 0:
                out[k, idx] = recorded
        return out

    def body(c, step):
        return social_force_step(*c, t0 + step * h, start, goal, speed, t_enter, h, p, jnp)

    _, recorded = jax.lax.scan(body, carry, jnp.arange(total))
    return recorded[n_warm::every]


def _mask_outside(tracks, half_width: float, xp: Any = np):
    """NaN out the samples of ``tracks`` (T, P, 2) outside the square or after a pedestrian's first exit from
    it, so each track is one contiguous run of present samples."""
    inside = xp.all(xp.abs(tracks) <= half_width, axis=-1)        # NaN compares False
    entered = xp.cumsum(inside, axis=0) > 0
    left = xp.cumsum(entered & ~inside, axis=0) > 0
    return xp.where((inside & ~left)[..., None], tracks, np.nan)


def _timing(params: SyntheticCrowdParams, steps: int, dt: float, history: int) -> tuple[int, float, int, float, float]:
    if steps < 0 or history < 0:
        raise ValueError(f"steps={steps} and history={history} must be >= 0")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt} must be a positive finite number")
    every = max(1, round(dt / params.sim_dt))
    h = dt / every
    n_warm = math.ceil(params.warm_up / h - 1e-9)
    t_first, t_last = -history * dt, steps * dt
    return every, h, n_warm, t_first - n_warm * h, t_last


def synthetic_crowd(rng: np.random.Generator, params: SyntheticCrowdParams, steps: int, dt: float = 0.4,
                    history: int = 7) -> np.ndarray:
    """Simulate a synthetic crowd that ignores the robot.

    Args:
        rng: the only source of randomness (same state -> identical output).
        params: crowd settings.
        steps: samples after t = 0 (the episode length).
        dt: sampling interval in s; the integration step is ``dt / round(dt / sim_dt)`` (``sim_dt`` if ``dt``
            is a multiple of it).
        history: samples before t = 0.

    Returns:
        (history + steps + 1, P, 2) positions in m at times (k − history)·dt, k = 0..history+steps, with
        ``P = num_pedestrians`` in order of entry time; NaN (x and y together) where a pedestrian is absent
        (before entering / after leaving the square; pedestrians that leave before the first sample or enter
        after the last are NaN throughout). Each pedestrian's finite samples are one contiguous run.

    Raises:
        ValueError: ``steps`` or ``history`` negative, ``dt`` not a positive finite number.
    """
    every, h, n_warm, t0, t_last = _timing(params, steps, dt, history)
    start, goal, speed, t_enter = _sample_pedestrians(rng, params, t0, t_last)
    tracks = _simulate(start, goal, speed, t_enter, t0, h, n_warm, history + steps + 1, every, params, np)
    return _mask_outside(tracks, params.half_width, np)


def synthetic_crowd_jax(key: jax.Array, params: SyntheticCrowdParams, steps: int, dt: float = 0.4,
                        history: int = 7) -> jax.Array:
    """``synthetic_crowd`` drawn from a JAX key and simulated in one ``lax.scan`` (jit- and vmap-able; same
    shapes and NaN structure, JAX's default float)."""
    every, h, n_warm, t0, t_last = _timing(params, steps, dt, history)
    start, goal, speed, t_enter = sample_pedestrians(key, params, t0, t_last)
    tracks = _simulate(start, goal, speed, t_enter, t0, h, n_warm, history + steps + 1, every, params, jnp)
    return _mask_outside(tracks, params.half_width, jnp)


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5))
def synthetic_crowd_bank(key: jax.Array, num: int, params: SyntheticCrowdParams, steps: int, dt: float = 0.4,
                         history: int = 7) -> jax.Array:
    """``num`` crowds of ``synthetic_crowd_jax`` from the keys ``split(key, num)``: (num, history + steps + 1,
    P, 2) (one compilation per setting)."""
    keys = jax.random.split(key, num)
    return jax.vmap(lambda k: synthetic_crowd_jax(k, params, steps, dt, history))(keys)
