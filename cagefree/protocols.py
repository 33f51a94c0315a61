"""The contracts between envs, filters and planners, as ``typing.Protocol``s (in the style of mctx's base.py).

An agent class names the protocol its model must satisfy (``Agent.Model``); ``agents.make`` and ``from_env``
check ``env.unwrapped.model`` against it with ``check_model`` and raise ``ValueError`` listing what is
missing. Any object with these members works: a user's own model needs nothing else (see the README's
pendulum example). Shapes: n state, m control; times ``t`` are absolute, in seconds.
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

Array = Any  # a jax.Array or np.ndarray
Belief = Any  # a pytree of arrays (e.g. cagefree.filters.GaussianBelief)


@runtime_checkable
class TrajectoryModel(Protocol):
    """What iLQG, iLEQG and RAT iLQR plan on: ``x⁺ = dynamics(x, u, t) + w``, ``w ~ N(0, noise_cov)``.

    Methods are pure, jit-able JAX functions; the model must be hashable (a frozen dataclass) so that
    agents with equal models share compiled code.
    """

    dt: float                 # s, one control step
    action_dim: int           # m
    action_low: np.ndarray    # (m,)
    action_high: np.ndarray   # (m,)
    noise_cov: Array          # (n, n) W of the planner's Gaussian noise model, positive definite

    def split_observation(self, observation: np.ndarray) -> tuple[np.ndarray, float]:
        """Env observation -> (state x (n,), time t in s)."""

    def dynamics(self, x: Array, u: Array, t: Array) -> Array:
        """Noiseless step f(x (n,), u (m,), t) -> (n,)."""

    def cost(self, x: Array, u: Array, t: Array) -> Array:
        """Stage cost c(x, u, t) -> ()."""

    def terminal_cost(self, x: Array, t: Array) -> Array:
        """Terminal cost h(x, t) -> ()."""


@runtime_checkable
class CurvatureModel(TrajectoryModel, Protocol):
    """A trajectory model that also supplies positive semidefinite approximations of its costs' Hessians
    (e.g. Gauss-Newton: the curvature of a convex function of a feature along the feature's gradient only).
    iLQG/iLEQG/RAT iLQR use them in place of projecting the exact Hessians onto the PSD cone, which costs an
    eigendecomposition per knot and iteration."""

    def cost_hessian(self, x: Array, u: Array, t: Array) -> Array:
        """PSD approximation of ∇²c at (x, u), (n+m, n+m) in (x, u) order."""

    def terminal_cost_hessian(self, x: Array, t: Array) -> Array:
        """PSD approximation of ∇²h at x, (n, n)."""


@runtime_checkable
class SampledNoiseModel(TrajectoryModel, Protocol):
    """A trajectory model that can also sample the noise it is scored on (PETS)."""

    def sample_true_noise(self, key: Array, shape: tuple[int, ...]) -> Array:
        """Noise draws (*shape, n) from a jax.random key."""


@runtime_checkable
class BeliefTransitionModel(Protocol):
    """What MCTS-DPW and the sampled greedy plan on: the belief MDP as a generative model. ``r`` is the part of
    the state the planner knows exactly (a robot state, a step index; shape (0,) if there is none), the
    belief a pytree of arrays; actions are whatever the env's action space holds (a Discrete index or a
    Box vector)."""

    observation_noise_shape: tuple[int, ...]  # shape of the N(0, I) draws ``belief_transition`` takes

    def split_belief_observation(self, observation: np.ndarray) -> tuple[Array, Belief, float]:
        """Belief-env observation -> (r, belief, time t in s); raises ValueError on a bad shape."""

    def belief_transition(self, r: Array, belief: Belief, u: Array, z: Array) -> tuple[Array, Belief, Array]:
        """The belief MDP's generative step: apply u over one env step, one update with an observation sampled
        from z ~ N(0, I); returns (r', belief', reward). For a belief env this is its reward."""


@runtime_checkable
class BeliefModel(BeliefTransitionModel, Protocol):
    """What SACBP and the gradient greedy plan on (MCTS-DPW too, through ``belief_transition``): a belief
    (over what the robot cannot see, and over its own state where that is uncertain) that flows with the
    control and is updated every ``dt`` seconds from an observation, plus ``r``, the robot state the planner
    knows exactly (shape (0,) if there is none).

    Control u (m,) is held over cells of ``dtc`` seconds. The running cost (per second) must be
    ``ℓ_b(r, b) + ½uᵀ diag(control_cost_diag) u`` (SAC's mode insertion gradient relies on that form).
    Optional: ``nominal_policy(r, belief) -> u``, SACBP's nominal over the coming interval and MCTS-DPW's
    rollout policy (``rollout="model"``); without it the nominal is zero.
    """

    dt: float                       # s, observation / env step interval (a multiple of dtc)
    dtc: float                      # s, control discretisation of the planners
    action_low: np.ndarray          # (m,)
    action_high: np.ndarray         # (m,)
    control_cost_diag: Array        # (m,) diagonal of the running cost's control term

    def belief_flow(self, r: Array, belief: Belief, u: Array) -> tuple[Array, Belief]:
        """One control cell of dtc seconds: the robot's motion and the belief's prediction under u."""

    def belief_update(self, belief: Belief, r: Array, y: Array) -> Belief:
        """Measurement update with observation y taken at robot state r."""

    def sample_observation(self, predicted: Belief, r: Array, z: Array) -> Array:
        """An observation the robot at r may receive under the predicted belief; z ~ N(0, I) of
        ``observation_noise_shape``."""

    def running_cost(self, r: Array, belief: Belief, u: Array) -> Array:
        """Running cost per second -> ()."""

    def terminal_cost(self, belief: Belief) -> Array:
        """Cost of the belief at the end of the horizon -> ()."""


@runtime_checkable
class FlatBeliefModel(Protocol):
    """What belief iLQG (van den Berg, Patil & Alterovitz 2012) plans on: the belief (and the exactly known
    robot state r, if any) as one flat vector b (d,), and its stochastic one-step dynamics
    ``b⁺ = flat_belief_step(b, u, z)``: u held over ``dt`` seconds, then the filter's update with the
    observation that z ~ N(0, I) of ``observation_noise_shape`` draws (z = 0: the most likely observation).
    Only the entries ``flat_stochastic_dims`` (a Gaussian belief's mean) may depend on z; the planner expands
    the step to first order in z. Functions are pure and jit-able; the model must be hashable."""

    dt: float                                 # s, one step (the env step)
    action_low: np.ndarray                    # (m,)
    action_high: np.ndarray                   # (m,)
    observation_noise_shape: tuple[int, ...]  # shape of z
    flat_stochastic_dims: tuple[int, ...]     # the entries of b that an observation moves

    def split_belief_observation(self, observation: np.ndarray) -> tuple[Array, Belief, float]:
        """Belief-env observation -> (r, belief, time t in s); raises ValueError on a bad shape."""

    def flat_belief(self, r: Array, belief: Belief) -> Array:
        """(r, belief) -> b (d,)."""

    def flat_belief_step(self, b: Array, u: Array, z: Array) -> Array:
        """One step: b (d,), u (m,), z ~ N(0, I) -> b⁺ (d,)."""

    def flat_belief_cost(self, b: Array, u: Array) -> Array:
        """Cost of one step from b under u (not per second) -> ()."""

    def flat_terminal_cost(self, b: Array) -> Array:
        """Cost of the final belief -> ()."""

    def flat_belief_error(self, b: Array, b_ref: Array) -> Array:
        """The deviation b ⊖ b_ref (d,) a feedback gain acts on (b − b_ref, with angles wrapped)."""

    def flat_belief_is_valid(self, b: Array) -> Array:
        """Whether b is a belief (finite, covariance positive definite) -> bool ()."""

    def flat_nominal_policy(self, b: Array) -> Array:
        """The nominal control at b (m,), the solver's initialisation and the fallback policy."""



@runtime_checkable
class TLQGModel(Protocol):
    """What T-LQG (``cagefree.agents.tlqg``) plans on: the belief as ONE Gaussian N(x̄, P) over a joint state x
    (n,) (the robot's exactly known part with zero variance), a discrete step over ``dt``, an observation
    model with its noise, and belief costs. T-LQG optimises the controls of the nominal trajectory through the
    EKF covariance recursion ``P⁻ = A P Aᵀ + Q``, ``P⁺ = (I − K H) P⁻``, ``K = P⁻Hᵀ(HP⁻Hᵀ + M R Mᵀ)⁻¹`` with
    ``A = ∂f/∂x`` at (x, u) and ``H = ∂h/∂x``, ``M = ∂h/∂v``, ``R`` at the next state (x⁺, u), v = 0.

    Methods are pure, jit-able JAX functions of unbatched arrays; the model must be hashable (a frozen
    dataclass). Optional: ``tlqg_nominal(x) -> u`` (m,), the controller whose roll-out from the current mean
    is the NLP's initial guess with ``initial_guess="nominal"``.
    """

    dt: float                       # s, one step of the plan (the env step)
    action_low: np.ndarray          # (m,)
    action_high: np.ndarray         # (m,)
    control_cost_diag: Array        # (m,) Cu: the LQR controller's control weight
    tlqg_blocks: tuple[tuple[int, int], ...]  # (start, stop) of x for each Gaussian block of the belief
    tlqg_lqr_state_cost: Array      # (n,) diagonal of Cs, the LQR controller's state weight
    tlqg_process_noise: Array       # (n, n) process noise per second (T-LQG adds it per step, see the agent)

    def split_belief_observation(self, observation: np.ndarray) -> tuple[Array, Belief, float]:
        """Belief-env observation -> (r, belief, time t in s); raises ValueError on a bad shape."""

    def tlqg_joint(self, r: Array, belief: Belief) -> tuple[Array, Array]:
        """The belief as one Gaussian over x: (mean (n,), covariance (n, n)), zero blocks between the
        belief's independent blocks and for the exactly known part."""

    def tlqg_step(self, x: Array, u: Array) -> Array:
        """Noiseless discrete step over dt, x⁺ = f(x (n,), u (m,)) (n,)."""

    def tlqg_observe(self, x: Array, u: Array, v: Array) -> Array:
        """Observation h(x (n,), u (m,), v) (p,) with the noise v (q,) inside, v ~ N(0, R(x, u))."""

    def tlqg_observation_noise(self, x: Array, u: Array) -> Array:
        """R(x, u) (q, q), the covariance of v."""

    def tlqg_stage_cost(self, x: Array, P: Array, u: Array) -> Array:
        """Stage cost per second of the belief N(x, P) reached by the step under u -> ()."""

    def tlqg_terminal_cost(self, x: Array, P: Array) -> Array:
        """Terminal cost of the belief N(x, P) at the end of the horizon -> ()."""


@runtime_checkable
class ErgodicModel(Protocol):
    """What ergodic exploration plans on: a robot whose position moves in a rectangular workspace
    [domain_low, domain_high] ⊂ Rᵈ, and a map of how much the robot would learn by measuring at a point, given
    the current belief (the target distribution the trajectory's time average should match).

    ``robot_step`` and ``information_density`` are pure, jit-able JAX functions; ``robot_step`` must be
    differentiable in u (the planner follows its gradient). Control u (m,) is held for one ``dt``; the planner's
    control cost is ``½uᵀ diag(control_cost_diag) u`` per second.
    """

    dt: float                       # s, one env step = one planning step
    action_low: np.ndarray          # (m,)
    action_high: np.ndarray         # (m,)
    control_cost_diag: Array        # (m,)
    domain_low: np.ndarray          # (d,) lower corner of the workspace
    domain_high: np.ndarray         # (d,) upper corner (> domain_low)

    def split_belief_observation(self, observation: np.ndarray) -> tuple[Array, Belief, float]:
        """Belief-env observation -> (robot state r, belief, time t in s); raises ValueError on a bad shape."""

    def robot_step(self, r: Array, u: Array) -> Array:
        """The robot state after holding u for ``dt``."""

    def robot_position(self, r: Array) -> Array:
        """The robot's position in the workspace, (d,)."""

    def information_density(self, r: Array, belief: Belief, points: Array) -> Array:
        """Non-negative information value of measuring at each of ``points`` (P, d) under ``belief`` -> (P,)
        (any scale: the planner normalises it over the workspace)."""


@runtime_checkable
class SampledCostModel(Protocol):
    """What RSSAC, nominal search and exhaustive search plan on: a deterministic, control-affine system
    whose cost depends on an uncertain world known only through samples (e.g. predicted futures of
    other agents), so a control schedule U (T, m) on the ``dtc`` grid has one cost per sample.

    ``plan_inputs`` reads the planner's inputs from the env's observation and ``info`` (NumPy pytrees);
    the other methods are pure, jit-able JAX functions (shapes fixed per context shape). The running cost's
    control part must be ``½uᵀ diag(control_cost_diag) u`` and the dynamics control-affine (SAC's mode
    insertion gradient relies on both).
    """

    dt: float                       # s per env step (the replanning interval)
    dtc: float                      # s, the control grid
    dto: float                      # s, the sampling interval of the world's samples
    action_dim: int                 # m
    control_cost_diag: Array        # (m,)

    def plan_inputs(self, observation: np.ndarray, info: dict) -> tuple[Array, float, Any]:
        """Env observation and info -> (state x (n,), time t in s, context pytree)."""

    def project_control(self, u: Array) -> Array:
        """Controls (..., m) -> the nearest admissible ones (..., m)."""

    def sample_world(self, key: Array, context: Any, num_samples: int) -> Any:
        """``num_samples`` samples of the uncertain world given the context: a pytree with leading axis M."""

    def sample_costs(self, x: Array, t: Array, U: Array, context: Any, samples: Any) -> Array:
        """Cost of schedule U (T, m) from x at time t under each sample -> (M,)."""


@runtime_checkable
class PlannerSampleSink(Protocol):
    """An env whose truth may be drawn from the planner's own samples of the uncertain world (an experiment
    option, e.g. the authors' coupling of a simulated agent's motion to the planner's predictions). When
    ``wants_planner_samples`` is true, the evaluation loop hands it, after every ``act``, the agent's
    ``world_samples`` (the last ``SampledCostModel.sample_world`` draw, as the env's model made it; None
    when the agent draws none); the env uses them for its next draw and falls back to its own otherwise."""

    wants_planner_samples: bool

    def take_planner_samples(self, samples: Any) -> None: ...


@runtime_checkable
class TrajectoryPredictor(Protocol):
    """What a ``SampledCostModel`` may sample other agents' futures from (``cagefree.predictors``): measured
    position histories in, sampled future positions out, as a pure JAX function of the key."""

    dt: float                       # s between the histories' samples and between predicted steps
    horizon: int                    # predicted steps T

    def sample(self, key: Array, histories: Array, num_samples: int) -> Array:
        """(P, H, 2) positions, oldest first, the last one now -> (P, num_samples, T, 2) sampled positions at
        dt, 2·dt, …, T·dt from now; the same key and inputs give the same samples."""


@runtime_checkable
class BufferedCellModel(Protocol):
    """What BIC (buffered input cell) plans on: a planar double-integrator robot p̈ = u among other agents
    whose current positions are measured every ``dto`` seconds; ``½eᵀ(position_weight·I)e +
    ½uᵀ(control_weight·I)u`` reference-following cost."""

    dto: float                      # s, LQ step
    control_limit: float            # max ‖u‖₂
    position_weight: float
    control_weight: float

    def cell_inputs(self, observation: np.ndarray, info: dict
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """-> (position (2,), velocity (2,), others' measured positions (P, 2), reference positions (N, 2) at
        the next N steps of dto)."""


@runtime_checkable
class BeliefFilter(Protocol):
    """What ``BeliefWrapper`` needs to turn a POMDP env into its belief MDP.

    ``observation_low``/``high`` bound the flat float32 belief observation; ``initial`` and ``step`` return
    it together with the belief pytree and per-step metrics (e.g. an entropy). Optional:
    ``evaluate(belief, info) -> dict`` of estimation errors against the env's true ``info["state"]``.
    """

    observation_low: np.ndarray
    observation_high: np.ndarray

    def initial(self, observation: np.ndarray) -> tuple[Belief, np.ndarray, dict[str, float]]:
        """Belief before any action, from the env's first observation."""

    def step(self, belief: Belief, action: np.ndarray, observation: np.ndarray
             ) -> tuple[Belief, np.ndarray, float, dict[str, float]]:
        """(belief', flat observation, belief-space reward, metrics) after ``action`` and ``observation``."""


@runtime_checkable
class FunctionalTwin(Protocol):
    """A POMDP env whose step is a functional env's ``apply`` (``cagefree.functional``) under NumPy draws:
    what lets ``BeliefWrapper`` run the env step, the filter update, the reward and the belief observation as
    one compiled call. The env keeps its episode (its attributes, its NumPy generators): the wrapper reads
    the state and the draws from it before the call and hands the new state back after it.
    """

    def functional_twin(self) -> tuple[Any, Any]:
        """(functional env, its ``FunctionalParams``) with this env's params (cached: one object per params)."""

    def draw_noise(self) -> Any:
        """One step's draws in the layout of the twin's ``sample_noise`` (NumPy, float32), taken from this env's
        generators in the order ``step`` takes them (so the random stream is the class env's); raises
        ``RuntimeError`` as ``step`` does, before drawing, where the env cannot step (before reset, after the
        end)."""

    def functional_state(self) -> Any:
        """The episode's state as the twin's state pytree (NumPy leaves)."""

    def load_functional_state(self, state: Any, action: Any) -> tuple[bool, bool, dict[str, Any]]:
        """Take the state after ``action`` (NumPy leaves) as this env's; -> (terminated, truncated, info) as
        ``step`` returns them (the episode ends, ``render_mode="human"`` draws, as in ``step``)."""


def protocol_members(protocol: type) -> list[str]:
    """The attribute and method names a protocol requires (its own and its bases')."""
    names: list[str] = []
    for cls in reversed(protocol.__mro__):
        if cls is object or cls is Protocol or not getattr(cls, "_is_protocol", False):
            continue
        for name in list(getattr(cls, "__annotations__", {})) + [k for k, v in vars(cls).items() if callable(v)]:
            if not name.startswith("_") and name not in names:
                names.append(name)
    return names


def missing_members(obj: Any, protocol: type) -> list[str]:
    return [name for name in protocol_members(protocol) if not hasattr(obj, name)]


def belief_observation_error(model: Any, observation_space: Any) -> str | None:
    """Why observations of ``observation_space`` are not belief observations of ``model`` (a
    ``BeliefTransitionModel``), or None: the space must be a Box that ``model.split_belief_observation``
    accepts (it raises ValueError on a bad shape; it is tried on the box's centre, 0 clipped into the box
    along unbounded axes)."""
    low, high = getattr(observation_space, "low", None), getattr(observation_space, "high", None)
    if low is None or high is None or np.shape(low) != getattr(observation_space, "shape", None):
        return f"the observation space {observation_space} is not a Box"
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    bounded = np.isfinite(low) & np.isfinite(high)
    point = np.where(bounded, (np.where(bounded, low, 0) + np.where(bounded, high, 0)) / 2, np.clip(0.0, low, high))
    try:
        with np.errstate(all="ignore"):
            model.split_belief_observation(point.astype(np.float32))
    except ValueError as err:
        return f"{type(model).__name__}.split_belief_observation rejects its observations ({err})"
    return None


def _article(name: str) -> str:
    return f"{'an' if name[:1] in 'AEIOU' else 'a'} {name}"


def check_model(model: Any, protocol: type, who: str) -> None:
    """Raise ValueError unless ``model`` has every member of ``protocol``; the message says what ``who``
    needs and what the model provides instead."""
    if model is None:
        raise ValueError(f"{who} needs {_article(protocol.__name__)} model, but the env provides no `model` attribute "
                         f"(env.unwrapped.model)")
    missing = missing_members(model, protocol)
    if missing:
        provides = [p.__name__ for p in (TrajectoryModel, SampledNoiseModel, CurvatureModel, BeliefModel,
                                         BeliefTransitionModel, ErgodicModel, TLQGModel, FlatBeliefModel,
                                         SampledCostModel, BufferedCellModel)
                    if not missing_members(model, p)]
        raise ValueError(f"{who} needs {_article(protocol.__name__)} model (cagefree.protocols), but "
                         f"{type(model).__name__} lacks {missing}; it provides "
                         f"{' and '.join(provides) if provides else 'none of the planner protocols'}")
