"""Crowd navigation (thesis chapter 4): a double-integrator robot crosses a crowd known through samples.

Robot state ``x = (px, py, vx, vy)`` (m, m/s), control ``u`` (m/s², ``‖u‖₂ ≤ control_limit``),
``ẋ = (v, u)``, explicit Euler at ``dtc`` = 0.02 s. Pedestrians are measured every ``dto`` = 0.4 s
(positions only, held in between) and do not react to the robot.

Cost per second (thesis 4.5-4.6, the authors' values, ``reference_code_facts.md`` §4.2)::

    ½ eᵀ(position_weight·I)e + ½ uᵀ(control_weight·I)u + Σ_i α·exp(−‖p − p_i‖² / (2λ)),   e = p − r(t)

terminal: ``terminal_weight`` × (position + pedestrian terms). ``r(t)`` is a straight line from
``reference.start`` (at ``reference.start_time``) to the goal at ``reference.speed``, held at the goal.

Scenes (``scene``): ``synthetic`` (a built-in social-force crowd, no data needed), ``eth``, ``hotel`` and
``univ`` (the thesis' windows of the ETH/UCY files, replayed) and ``intersection`` (one pedestrian with
Gaussian per-step velocities, Fig 4.5). Functions take ``xp`` = numpy (the env) or jax.numpy (planners).
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.config import Validated, param, whole_ratio
from cagefree.predictors import ConstantVelocityPredictor, GaussianVelocityPredictor
from cagefree.predictors import make as make_predictor
from cagefree.predictors.data import DT as DATA_DT
from cagefree.predictors.data import load_file, scene_dir


class SceneSpec(NamedTuple):
    """A scene's robot task and, for replayed scenes, its window of an ETH/UCY test file."""

    start: tuple[float, float]      # robot start, m (raw file coordinates for data scenes)
    goal: tuple[float, float]       # m
    speed: float                    # m/s, target speed of the reference
    steps: int                      # measurements after the start (episode = steps · dto)
    replan_error: float             # m, the reference is re-planned beyond this tracking error
    slots: int                      # planners pad the pedestrians to this many (≥ the most present at once)
    file: str = ""                  # data scenes: test file and its Trajectron++ start time index
    data_scene: str = ""
    start_index: int = 0


SCENES: dict[str, SceneSpec] = {  # reference_code_facts.md §4.7-4.8; data/eth_ucy/README.md
    "eth": SceneSpec((5.0, 0.5), (5.0, 8.9), 0.7, 25, 2.0, 16, "biwi_eth.txt", "eth", 905),       # 4-11 present
    "hotel": SceneSpec((-1.5, -8.5), (3.5, 0.0), 1.0, 25, 2.0, 8, "biwi_hotel.txt", "hotel", 401),  # 4-7
    "univ": SceneSpec((13.0, 8.0), (2.5, 2.5), 0.7, 50, 2.0, 64, "students001.txt", "univ", 103),  # 36-54
    "synthetic": SceneSpec((0.0, -5.0), (0.0, 5.0), 1.0, 25, 2.0, 32),                            # 5-21
    "intersection": SceneSpec((-5.0, 0.0), (5.0, 0.0), 1.0, 25, 5.0, 8),
}
DATA_SCENES = ("eth", "hotel", "univ")
DATA_ENV = "CAGEFREE_DATA"  # environment variable naming the ETH/UCY folder when data_dir is None
HISTORY = 8  # measurements per pedestrian in info["pedestrians"] and in the predictors' input
HORIZON = 12  # measurement steps the predictors look ahead and BIC's reference covers (4.8 s at dto = 0.4 s)
PREDICTORS = ("constant_velocity", "learned")  # values of CrowdNavigationParams.predictor
LEARNED_HELD_OUT = {"synthetic": "eth"}  # the learned predictor's split per scene where it is not the scene itself
PADDING = 1e3  # m, where padded pedestrian slots sit (masked anyway); paths within PADDING / 10 are real


@dataclass(frozen=True)
class CrowdNavigationParams(Validated):
    """Scenario settings; defaults are the authors' values (``reference_code_facts.md`` §4)."""

    # Ranges: times <= 10 s with 1 to 10_000 Euler steps dtc per env step and 1 to 10_000 env steps per
    # measurement (so an episode has at most 50 · 10_000 steps), positions within ±1e4 m, weights <= 1e6.
    scene: str = param("synthetic", choices=tuple(SCENES))
    data_dir: str | None = None           # ETH/UCY folder (Trajectron++ ``raw`` layout) for the data scenes;
    # an os.PathLike is accepted and stored as str. None: the env reads $CAGEFREE_DATA (``DATA_ENV``)
    dt: float = param(0.1, gt=0, le=10)   # s per env step = replanning interval
    dtc: float = param(0.02, gt=0, le=10)  # s, Euler step of the robot and the cost
    dto: float = param(0.4, gt=0, le=10)  # s between pedestrian measurements
    max_steps: int | None = param(None, ge=1, le=10**6)  # env steps; None: the scene's (measurements · dto / dt)
    control_limit: float = param(5.0, gt=0, le=1e3)      # m/s², ‖u‖₂ bound
    position_weight: float = param(0.5, ge=0, le=1e6)
    control_weight: float = param(0.2, gt=0, le=1e6)
    collision_weight: float = param(100.0, ge=0, le=1e6)   # α
    collision_scale: float = param(0.2, ge=1e-4, le=1e4)   # λ, m²
    terminal_weight: float = param(0.1, ge=0, le=1e6)      # β for position and pedestrian terms
    goal_noise: float | None = param(None, ge=0, le=1e3)  # m, std of the per-episode goal shift; None: 1 (0 intersection)
    replan_error: float | None = param(None, gt=0, le=1e4)  # m; None: the scene's (2 m, 5 m intersection)
    synthetic_pedestrians: int = param(36, ge=0, le=1000)  # synthetic scene: pedestrians per episode (≈ 12.9 at once)
    num_observed: int = param(16, ge=1, le=1000)   # K nearest pedestrians in the RL observation (7 + 5K entries)
    collision_distance: float = param(0.4, gt=0, le=1e3)   # m, centre to centre
    intrusion_distance: float = param(0.8, gt=0, le=1e3)   # m, CrowdNav's discomfort distance
    success_radius: float = param(0.5, gt=0, le=1e4)       # m from the goal at the end
    # the planners' pedestrian predictor (``PREDICTORS``): "constant_velocity" (``prediction_noise``) or "learned"
    # (the mixture density network whose leave-one-out split held out this scene, so it never saw the scene's
    # files; the synthetic crowd uses the split that held out ETH (``LEARNED_HELD_OUT``), trained on every
    # other ETH/UCY sequence). The intersection always uses its exact Gaussian model.
    predictor: str = param("constant_velocity", choices=PREDICTORS)
    prediction_noise: float = param(0.1, ge=0, le=100)     # constant-velocity predictor's velocity random walk, m/s
    crossing_velocity: tuple[float, float] = param((0.0, 1.0), ge=-100, le=100, length=2)  # intersection: mean, m/s
    crossing_velocity_var: tuple[float, float] = param((0.01, 0.15), ge=0, le=1e4, length=2)  # (m/s)² per step
    crossing_start: tuple[float, float] = param((0.0, -5.0), ge=-1e4, le=1e4, length=2)          # m
    # intersection: "independent" (default) draws the pedestrian's steps by ``crossing_step``; "planner_samples" is
    # the authors' coupling: each new measured position is drawn uniformly from the planner's own samples of it
    # (handed over by the evaluation loop, ``protocols.PlannerSampleSink``), independently where there are none
    pedestrian_truth: str = param("independent", choices=("independent", "planner_samples"))
    # the reward (``REWARDS``): "thesis" = minus the cost above; "crowdnav" = ``crowdnav_reward`` (CrowdNav's
    # env.config values below), and an episode then terminates on a collision or on reaching the goal
    reward: str = param("thesis", choices=("thesis", "crowdnav"))
    goal_radius: float = param(0.2, gt=0, le=1e4)          # m: the goal is reached within it (CrowdNav: robot radius)
    discomfort_distance: float = param(0.2, ge=0, le=1e3)  # m between the bodies (centre distance − collision_distance)
    discomfort_penalty_factor: float = param(0.5, ge=0, le=1e6)  # per m·s
    success_reward: float = param(1.0, ge=-1e6, le=1e6)
    collision_penalty: float = param(-0.25, ge=-1e6, le=1e6)

    def __post_init__(self) -> None:
        if isinstance(self.data_dir, os.PathLike):
            object.__setattr__(self, "data_dir", os.fspath(self.data_dir))
        super().__post_init__()

    def check(self) -> None:
        whole_ratio(self, "dt", "dtc", 1, 10_000, " (Euler steps per env step)")
        whole_ratio(self, "dto", "dt", 1, 10_000, " (env steps per pedestrian measurement)")
        horizon = self.spec.steps * self.dto
        if self.max_steps is not None and self.max_steps * self.dt > horizon + 1e-9:
            raise ValueError(f"max_steps={self.max_steps} ({self.max_steps * self.dt:g} s) exceeds scene "
                             f"{self.scene!r}'s {horizon:g} s of pedestrian motion")
        if self.pedestrian_truth != "independent" and self.scene != "intersection":
            raise ValueError(f"pedestrian_truth={self.pedestrian_truth!r} needs scene 'intersection' (got "
                             f"{self.scene!r}): only its pedestrian is simulated from the model")
        if self.predictor == "learned" and self.scene == "intersection":
            raise ValueError("predictor='learned' is invalid for scene 'intersection': its pedestrian follows a known "
                             "Gaussian velocity model, which its planners use exactly; use predictor='constant_velocity'")
        if self.predictor == "learned" and abs(self.dto - DATA_DT) > 1e-9:
            raise ValueError(f"predictor='learned' was trained on steps of {DATA_DT} s: dto must be {DATA_DT}, "
                             f"got {self.dto}")
        if self.scene in DATA_SCENES and abs(self.dto - DATA_DT) > 1e-9:
            raise ValueError(f"scene {self.scene!r} replays data recorded every {DATA_DT} s: dto must be {DATA_DT}")

    @property
    def spec(self) -> SceneSpec:
        return SCENES[self.scene]

    @property
    def episode_steps(self) -> int:
        """Env steps per episode."""
        return self.max_steps or int(round(self.spec.steps * self.dto / self.dt))

    @property
    def goal_std(self) -> float:
        return self.goal_noise if self.goal_noise is not None else (0.0 if self.scene == "intersection" else 1.0)

    @property
    def reference_replan_error(self) -> float:
        return self.replan_error if self.replan_error is not None else self.spec.replan_error


# ----------------------------------------------------------------------------------------------
# Dynamics, reference and cost (xp = numpy or jax.numpy)
# ----------------------------------------------------------------------------------------------

def project_control(u, limit: float, xp: Any = jnp):
    """Scale controls (..., 2) onto the disc ‖u‖ ≤ limit (directions kept)."""
    norm = xp.sqrt((u * u).sum(axis=-1, keepdims=True))
    return u * xp.minimum(1.0, limit / xp.maximum(norm, 1e-12))


def robot_step(x, u, dtc: float, xp: Any = jnp):
    """Euler step of the double integrator: x (..., 4), u (..., 2) -> (..., 4)."""
    return xp.concatenate([x[..., :2] + dtc * x[..., 2:], x[..., 2:] + dtc * u], axis=-1)


def rollout(x, u, n: int, dtc: float, xp: Any = np):
    """The states after 0..n Euler steps (``robot_step``) under a constant u: x (4,), u (2,) -> (n + 1, 4),
    in closed form (v_i = v + i·dtc·u, p_i = p + i·dtc·v + i(i−1)/2·dtc²·u)."""
    i = xp.arange(n + 1, dtype=float)[:, None]
    p = x[:2] + i * dtc * x[2:] + (0.5 * i * (i - 1) * dtc * dtc) * u
    return xp.concatenate([p, x[2:] + i * dtc * u], axis=1)


def reference(t, start, start_time, goal, speed, xp: Any = jnp):
    """r(t) (..., 2) for times t (...): from ``start`` at ``start_time`` straight to ``goal`` at ``speed``,
    then held."""
    d = goal - start
    length = xp.sqrt((d * d).sum())
    s = xp.minimum(xp.maximum((t - start_time) * speed, 0.0), length)
    return start + d * (s / xp.maximum(length, 1e-9))[..., None]


def proximity_cost(p, others, mask, params: CrowdNavigationParams, xp: Any = jnp):
    """Σ_i mask_i α exp(−‖p − p_i‖²/(2λ)): p (..., 2), others (..., P, 2), mask (..., P) -> (...)."""
    diff = p[..., None, :] - others
    d2 = (diff * diff).sum(axis=-1)
    return params.collision_weight * (mask * xp.exp(-d2 / (2.0 * params.collision_scale))).sum(axis=-1)


def tracking_cost(p, r, params: CrowdNavigationParams, xp: Any = jnp):
    """½ eᵀ(position_weight·I)e, e = p − r."""
    e = p - r
    return 0.5 * params.position_weight * (e * e).sum(axis=-1)


def control_cost(u, params: CrowdNavigationParams, xp: Any = jnp):
    return 0.5 * params.control_weight * (u * u).sum(axis=-1)


def crowdnav_reward(distance, goal_distance, params: CrowdNavigationParams, xp: Any = jnp):
    """CrowdNav's reward of one env step (vita-epfl/CrowdNav ``crowd_sim/envs/crowd_sim.py`` ``step``, values of
    its ``env.config``): ``collision_penalty`` (−0.25) on a collision, else ``success_reward`` (+1) on reaching
    the goal, else ``(dmin − discomfort_distance) · discomfort_penalty_factor · dt`` when dmin <
    ``discomfort_distance`` (0.2 m, factor 0.5, dt the env step in s), else 0.

    Distances map to ours: CrowdNav's dmin is the smallest gap between the bodies (centre distance minus both
    radii, 0.3 m each there) over the step; ours is ``distance`` (the step's min centre distance, m, over its
    0.02-s sub-steps; inf without pedestrians) − ``collision_distance`` (0.4 m: our collision test is a centre
    distance below it, i.e. radii summing to 0.4 m), so a collision is dmin < 0 as in CrowdNav and discomfort is a
    centre distance below 0.6 m. The goal is reached when ``goal_distance`` (m, the robot's centre to the goal at
    the end of the step) < ``goal_radius`` (CrowdNav: the robot's radius; ours 0.2 m = half of 0.4 m).
    CrowdNav's time-out (reward 0 from ``time_limit`` − 1 s on) is not copied: our episodes are truncated at
    the scene's horizon and the last step is rewarded like any other. -> () float."""
    gap = distance - params.collision_distance
    discomfort = (gap - params.discomfort_distance) * params.discomfort_penalty_factor * params.dt
    return xp.where(gap < 0.0, params.collision_penalty,
                    xp.where(goal_distance < params.goal_radius, params.success_reward,
                             xp.where(gap < params.discomfort_distance, discomfort, 0.0)))


def crowdnav_terminated(distance, goal_distance, params: CrowdNavigationParams, xp: Any = jnp):
    """Whether a step ends the episode: under ``reward="crowdnav"`` a collision or reaching the goal (as in
    CrowdNav); never under ``"thesis"``. -> () bool."""
    ended = (distance < params.collision_distance) | (goal_distance < params.goal_radius)
    return xp.logical_and(params.reward == "crowdnav", ended)


# ----------------------------------------------------------------------------------------------
# Scenes: pedestrian positions on the dto grid
# ----------------------------------------------------------------------------------------------

def replay_path(data_dir: str | Path, scene: str) -> Path:
    """The ETH/UCY test file a data scene replays (FileNotFoundError naming the expected layout)."""
    spec = SCENES[scene]
    path = scene_dir(data_dir, spec.data_scene, "test") / spec.file
    if not path.is_file():
        raise FileNotFoundError(f"scene {scene!r} replays {path}, which does not exist: data_dir must hold the "
                                f"Trajectron++ layout raw/{spec.data_scene}/test/{spec.file}")
    return path


def resolve_data_dir(params: CrowdNavigationParams) -> CrowdNavigationParams:
    """``params`` with ``data_dir`` set for a data scene (None: the environment variable ``DATA_ENV``);
    unchanged for generated scenes. ValueError when a data scene has neither."""
    if params.scene not in DATA_SCENES or params.data_dir is not None:
        return params
    if not os.environ.get(DATA_ENV):
        raise ValueError(f"scene {params.scene!r} replays the ETH/UCY files: pass config={{'data_dir': ...}} "
                         f"or set the environment variable {DATA_ENV} to a folder holding "
                         f"raw/{params.spec.data_scene}/test/{params.spec.file} (the Trajectron++ layout), or use "
                         f"scene='synthetic'")
    return dataclasses.replace(params, data_dir=os.environ[DATA_ENV])


def replay_fingerprint(data_dir: str | Path, scene: str) -> str:
    """sha256 of the replayed file's bytes (results depend on its contents, not its path)."""
    return hashlib.sha256(replay_path(data_dir, scene).read_bytes()).hexdigest()


def load_replay(data_dir: str | Path, scene: str) -> tuple[np.ndarray, np.ndarray]:
    """The thesis' window of a data scene: positions (HISTORY − 1 + steps + 1, P, 2), m, rows at times
    (k − HISTORY + 1)·0.4 s (NaN where absent), and the pedestrian ids (P,); P counts the pedestrians present
    in the window (16 ETH, 8 HOTEL, 95 UNIV).

    Raises FileNotFoundError naming the expected file, ValueError for a malformed one.
    """
    spec = SCENES[scene]
    path = replay_path(data_dir, scene)
    tracks = load_file(path)
    first = spec.start_index - (HISTORY - 1)
    rows = HISTORY + spec.steps
    present = [tr for tr in tracks if tr.start <= spec.start_index + spec.steps
               and tr.start + len(tr) - 1 >= spec.start_index]
    positions = np.full((rows, len(present), 2), np.nan)
    for i, tr in enumerate(present):
        lo, hi = max(tr.start, first), min(tr.start + len(tr), first + rows)
        positions[lo - first:hi - first, i] = tr.positions[lo - tr.start:hi - tr.start]
    if not present:
        raise ValueError(f"{path} has no pedestrian in the window of scene {scene!r} (time index "
                         f"{spec.start_index}…{spec.start_index + spec.steps}); is it the original file?")
    return positions, np.asarray([tr.ped_id for tr in present])


def crossing_pedestrian(rng: np.random.Generator, params: CrowdNavigationParams) -> np.ndarray:
    """The intersection's pedestrian: (HISTORY + steps, 1, 2) positions, NaN before t = 0; from
    ``crossing_start``, p_{k+1} = p_k + dto·v_k with v_k ~ N(crossing_velocity, diag(crossing_velocity_var)).

    The authors' code drew the new position uniformly from the planner's own 30 samples of the next step;
    this is the same distribution drawn independently of the planner.
    """
    return crossing_path(rng.standard_normal((params.spec.steps, 2)), params, np)


def crossing_step(previous, z, params: CrowdNavigationParams, xp: Any = jnp):
    """The crossing pedestrian's next position from the previous one (..., 2) and 2 standard normals z (..., 2):
    previous + dto·v, v = crossing_velocity + sqrt(crossing_velocity_var)·z."""
    return previous + params.dto * (xp.asarray(params.crossing_velocity) + np.sqrt(params.crossing_velocity_var) * z)


def crossing_path(z, params: CrowdNavigationParams, xp: Any = jnp):
    """``crossing_pedestrian`` from its standard-normal draws z (steps, 2) -> (HISTORY + steps, 1, 2): rows from
    ``crossing_start`` by ``crossing_step``, NaN before."""
    rows = [xp.asarray(params.crossing_start, z.dtype)]
    for z_k in z:
        rows.append(crossing_step(rows[-1], z_k, params, xp))
    return xp.concatenate([xp.full((HISTORY - 1, 1, 2), np.nan, z.dtype), xp.stack(rows)[:, None]])


def fill_histories(history: np.ndarray) -> np.ndarray:
    """(P, H, 2) histories with leading NaN rows (not yet measured) -> the first measurement repeated
    (a pedestrian seen once is predicted static)."""
    finite = np.isfinite(history[..., 0])
    first = np.argmax(finite, axis=1)
    idx = np.maximum(np.arange(history.shape[1])[None, :], first[:, None])
    return history[np.arange(history.shape[0])[:, None], idx]


def measurement_counts(history: np.ndarray) -> np.ndarray:
    """(P, H, 2) histories with leading NaN rows -> (P,) number of measurements."""
    return np.isfinite(history[..., 0]).sum(axis=1)


def padded_size(n: int, slots: int = 8) -> int:
    """Pedestrian count padded to ``slots`` or, beyond it, to the next power of two (fixed shapes bound the
    planners' recompilations)."""
    return max(slots, 1 << max(0, int(n) - 1).bit_length())


# ----------------------------------------------------------------------------------------------
# The planners' model
# ----------------------------------------------------------------------------------------------

class Measurements(NamedTuple):
    """The env's ``info["pedestrians"]``: the present pedestrians' measured positions (a tuple, not a dict,
    so that vector envs keep it whole although P varies)."""

    ids: np.ndarray           # (P,) pedestrian ids
    history: np.ndarray       # (P, HISTORY, 2) last measurements, oldest first, m (first one repeated before)
    num_measured: np.ndarray  # (P,) how many of the rows are real measurements (1..HISTORY)
    time: float               # s, time of the last measurement


class Context(NamedTuple):
    """What the planners know besides the robot state (jit-able pytree; P padded, see ``padded_size``)."""

    histories: jnp.ndarray         # (P, HISTORY, 2) measured positions, oldest first, m
    mask: jnp.ndarray              # (P,) 1 for a present pedestrian, 0 for padding
    measured_at: jnp.ndarray       # () time of the last measurement, s
    reference: jnp.ndarray         # (6,) start (2), start_time, goal (2), speed


@dataclass(frozen=True)
class CrowdNavigationModel:
    """The robot's model for RSSAC, nominal/exhaustive search (``SampledCostModel``) and BIC
    (``BufferedCellModel``). Pedestrian futures come from ``predictor`` (``params.predictor``: constant
    velocity or the learned one; the exact Gaussian model in the intersection). Hashable: planners with equal models share compiled code."""

    params: CrowdNavigationParams

    @property
    def dt(self) -> float:
        return self.params.dt

    @property
    def dtc(self) -> float:
        return self.params.dtc

    @property
    def dto(self) -> float:
        return self.params.dto

    action_dim = 2

    @property
    def control_cost_diag(self) -> np.ndarray:
        return np.full(2, self.params.control_weight, np.float32)

    @property
    def control_limit(self) -> float:
        return self.params.control_limit

    @property
    def position_weight(self) -> float:
        return self.params.position_weight

    @property
    def control_weight(self) -> float:
        return self.params.control_weight

    @cached_property
    def predictor(self):
        p = self.params
        if p.scene == "intersection":
            return GaussianVelocityPredictor(p.dto, HORIZON, p.crossing_velocity, p.crossing_velocity_var)
        if p.predictor == "learned":
            predictor = make_predictor("learned", held_out=LEARNED_HELD_OUT.get(p.scene, p.scene))
            if (predictor.layout.obs, predictor.horizon) != (HISTORY, HORIZON):
                raise ValueError(f"{predictor} maps {predictor.layout.obs} measurements to {predictor.horizon} steps; "
                                 f"the planners need {HISTORY} -> {HORIZON}")
            return predictor
        return ConstantVelocityPredictor(p.dto, HORIZON, p.prediction_noise)

    # -- inputs from the env -------------------------------------------------------------------
    def plan_inputs(self, observation, info) -> tuple[np.ndarray, float, Context]:
        """Observation (robot state first, time at index 6) and ``info["pedestrians"]``,
        ``info["reference"]`` -> (x (4,), t, Context)."""
        peds, ref = _info(info)
        history = np.asarray(peds.history, np.float32).reshape(-1, HISTORY, 2)
        n = history.shape[0]
        size = padded_size(n, self.params.spec.slots)
        histories = np.zeros((size, HISTORY, 2), np.float32)
        mask = np.zeros(size, np.float32)
        if n:
            histories[:n] = history
            mask[:n] = 1.0
        histories[n:] = PADDING
        reference_ = np.concatenate([ref["start"], [ref["start_time"]], ref["goal"], [ref["speed"]]]).astype(np.float32)
        obs = np.asarray(observation, np.float32)
        return obs[:4], float(obs[6]), Context(histories, mask, np.float32(peds.time), reference_)

    def cell_inputs(self, observation, info):
        """BIC's inputs: position, velocity, the present pedestrians' last measurement (P, 2) and the
        reference at the next HORIZON measurement steps (HORIZON, 2)."""
        peds, ref = _info(info)
        obs = np.asarray(observation, np.float64)
        history = np.asarray(peds.history, np.float64).reshape(-1, HISTORY, 2)
        ts = obs[6] + self.dto * np.arange(1, HORIZON + 1)
        r = reference(ts, np.asarray(ref["start"]), ref["start_time"], np.asarray(ref["goal"]), ref["speed"], np)
        return obs[:2], obs[2:4], history[:, -1], r

    # -- jit-able planning functions -----------------------------------------------------------------
    def project_control(self, u):
        return project_control(u, self.params.control_limit)

    def sample_world(self, key, context: Context, num_samples: int):
        """(M, HORIZON + 1, 2, P): the last measurement then HORIZON predicted positions (x row, y row), per
        sample."""
        samples = self.predictor.sample(key, context.histories, num_samples)        # (P, M, HORIZON, 2)
        now = jnp.broadcast_to(context.histories[:, None, -1:], (samples.shape[0], num_samples, 1, 2))
        return jnp.transpose(jnp.concatenate([now, samples], axis=2), (1, 2, 3, 0))

    def sample_costs(self, x, t, U, context: Context, samples):
        """Cost of schedule U (T, 2) from x (4,) at time t under each sample (M, K, 2, P) -> (M,).

        Pedestrian positions are held: the last measurement until ``measured_at + dto``, prediction k over
        ``[measured_at + k·dto, measured_at + (k+1)·dto)``, the last one to the end of the horizon. For
        speed the robot's positions are laid on a grid aligned with the measurements, (blocks, dto/dtc),
        so each block meets one set of positions by broadcasting (no gather)."""
        p = self.params
        ref = context.reference
        T = U.shape[0]
        x_end, xs = jax.lax.scan(lambda x_, u: (robot_step(x_, u, p.dtc), x_), x, U)  # xs: x_0..x_{T-1}
        times = t + p.dtc * jnp.arange(T + 1, dtype=U.dtype)
        positions = jnp.concatenate([xs[:, :2], x_end[None, :2]], axis=0)           # (T + 1, 2)
        refs = reference(times, ref[:2], ref[2], ref[3:5], ref[5])
        track = tracking_cost(positions, refs, p)
        weights = jnp.concatenate([jnp.full(T, p.dtc, U.dtype), jnp.full(1, p.terminal_weight, U.dtype)])
        deterministic = jnp.sum(weights * track) + jnp.sum(control_cost(U, p)) * p.dtc
        per = int(round(p.dto / p.dtc))
        blocks = -(-(T + per) // per)                                              # covers any offset < per
        offset = jnp.clip(jnp.round((t - context.measured_at) / p.dtc).astype(jnp.int32), 0, per - 1)
        pad = blocks * per - (T + 1)
        grid = jax.lax.dynamic_slice(jnp.concatenate([jnp.zeros((per - 1, 2), U.dtype), positions,
                                                      jnp.zeros((pad, 2), U.dtype)]), (per - 1 - offset, 0),
                                     (blocks * per, 2)).reshape(blocks, per, 2)
        w = jax.lax.dynamic_slice(jnp.concatenate([jnp.zeros(per - 1, U.dtype), weights, jnp.zeros(pad, U.dtype)]),
                                  (per - 1 - offset,), (blocks * per,)).reshape(blocks, per)
        held = samples[:, np.minimum(np.arange(blocks), samples.shape[1] - 1)]     # (M, blocks, 2, P)
        d2 = ((grid[None, :, :, 0, None] - held[:, :, None, 0]) ** 2
              + (grid[None, :, :, 1, None] - held[:, :, None, 1]) ** 2)             # (M, blocks, per, P)
        near = p.collision_weight * jnp.sum(context.mask * jnp.exp(-d2 / (2.0 * p.collision_scale)), axis=-1)
        return deterministic + jnp.sum(w * near, axis=(1, 2))


def _info(info) -> tuple[Measurements, dict]:
    if not isinstance(info, dict) or not isinstance(info.get("pedestrians"), Measurements) or "reference" not in info:
        raise ValueError("crowd-navigation planners need the env's info dict (keys 'pedestrians' and "
                         "'reference'): call agent.act(observation, info)")
    return info["pedestrians"], info["reference"]
