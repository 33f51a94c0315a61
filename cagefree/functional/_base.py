"""What every functional env shares: gymnax's ``Environment`` with the scenario params inside gymnax params,
each transition split into a noise draw and a deterministic application, and the belief-MDP composition.

A scenario's functional env subclasses ``FunctionalEnv`` and provides

- ``pomdp_id`` / ``params_class``: the Gymnasium id it mirrors and its params dataclass (``Validated``);
- ``initial(key, params) -> (obs, state)``: the reset (state is a ``flax.struct`` dataclass with ``time``);
- ``sample_noise(key, state, params) -> noise``: every random draw of one transition (a pytree of arrays);
- ``apply(state, action, noise, params) -> (obs, state, reward, terminated, info)``: the transition given the
  noise; ``action`` is already clipped into the action box (or an int32 for Discrete spaces);
- ``action_space`` / ``observation_space`` as gymnax spaces;
- for a POMDP with a belief id, ``model(params)``: the scenario model its filter factory takes.

Splitting a step into ``sample_noise`` and ``apply`` lets the tests drive a class env and its functional env
with the same draws (lockstep). ``step_env`` composes the two; gymnax's ``Environment.step`` adds the
truncation at ``params.max_steps_in_episode`` and the auto-reset, and returns
``obs, state, reward, terminated, truncated, info`` (gymnax 1.x) with ``info["final_observation"]``.

``FunctionalParams.scenario`` is a static (hashable) field: ``jit`` specialises on it, so a new config
recompiles, and params cannot be ``vmap``-ped over scenario values (batch over keys and states instead).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from cagefree.config import merge_config


@struct.dataclass
class FunctionalParams(environment.EnvParams):
    """gymnax params: ``max_steps_in_episode`` (truncation, the scenario's ``max_steps``) and the validated
    scenario params dataclass (static)."""

    scenario: Any = struct.field(pytree_node=False, default=None)


class FunctionalEnv(environment.Environment):
    """Base of the functional envs (see the module docstring for what a subclass provides)."""

    pomdp_id: str = ""
    params_class: type = type(None)

    def make_params(self, config: Mapping[str, Any] | None = None) -> FunctionalParams:
        """``config`` (keys of ``params_class``, validated as the Gymnasium env validates them) -> params."""
        scenario = merge_config(self.params_class(), config)
        return FunctionalParams(max_steps_in_episode=scenario.max_steps, scenario=scenario)

    @property
    def default_params(self) -> FunctionalParams:
        return self.make_params(None)

    @property
    def name(self) -> str:
        return self.pomdp_id

    # -- what a scenario provides ------------------------------------------------------------------
    def initial(self, key: jax.Array, params: FunctionalParams) -> tuple[jax.Array, Any]:
        raise NotImplementedError

    def sample_noise(self, key: jax.Array, state: Any, params: FunctionalParams) -> Any:
        raise NotImplementedError

    def model(self, params: FunctionalParams) -> Any:
        raise NotImplementedError(f"{self.name} has no belief id: it declares no model(params)")

    def apply(self, state: Any, action: jax.Array, noise: Any, params: FunctionalParams
              ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, jax.Array]]:
        raise NotImplementedError

    # -- gymnax hooks ------------------------------------------------------------------------------
    def reset_env(self, key: jax.Array, params: FunctionalParams):
        return self.initial(key, params)

    def step_env(self, key: jax.Array, state: Any, action: Any, params: FunctionalParams):
        action = prepare_action(action, self.action_space(params))
        return self.apply(state, action, self.sample_noise(key, state, params), params)

    def is_terminated(self, state: Any, params: FunctionalParams) -> jax.Array:
        return jnp.asarray(False)

    def costly_reset(self, params: FunctionalParams) -> bool:
        """Whether a reset costs much more than a step (then the vector adapters reset only the ended envs:
        ``cagefree.functional.batch.step_batch``)."""
        return False

    @property
    def num_actions(self) -> int:
        space = self.action_space(self.default_params)
        return int(space.n) if isinstance(space, spaces.Discrete) else int(space.shape[0])


def prepare_action(action: Any, space: spaces.Space) -> jax.Array:
    """The action as the class env would apply it: a Box action clipped into the box (float32), a Discrete
    one as int32 clipped into range (under ``jit`` nothing can raise; the vector adapters check actions at
    their NumPy boundary)."""
    if isinstance(space, spaces.Discrete):
        return jnp.clip(jnp.asarray(action).reshape(()).astype(jnp.int32), 0, space.n - 1)
    a = jnp.asarray(action, float).reshape(space.shape)  # float32, or float64 under jax_enable_x64
    return jnp.clip(a, space.low, space.high)


def box(low, high, dtype=jnp.float32) -> spaces.Box:
    """A gymnax Box from bound arrays of one shape."""
    low, high = jnp.asarray(low, dtype), jnp.asarray(high, dtype)
    return spaces.Box(low, high, low.shape, dtype)


# ------------------------------------------------------------------------------------------------
# Belief MDP: a POMDP functional env composed with its filter's pure functions.
# ------------------------------------------------------------------------------------------------

@struct.dataclass
class BeliefState:
    time: jax.Array
    pomdp: Any   # the POMDP env's state (the truth)
    belief: Any  # the filter's belief pytree


class BeliefFunctionalEnv(FunctionalEnv):
    """The belief MDP of ``pomdp`` under the filter ``make_filter(pomdp.model(params))``, as
    ``cagefree.wrappers.BeliefWrapper`` builds it for the Gymnasium ids: observation = the flat belief,
    reward = the filter's belief-space reward, ``info`` = the POMDP's info plus the filter's metrics and its
    optional estimation errors (``functional_evaluate(belief, info)``).

    The filter provides the pure functions ``functional_initial(obs) -> (belief, flat, metrics)`` and
    ``functional_step(belief, action, obs) -> (belief, flat, reward, metrics)`` that its ``initial``/``step``
    (what ``BeliefWrapper`` calls) jit; both take and return JAX arrays.
    """

    def __init__(self, pomdp: FunctionalEnv, make_filter: Callable[[Any], Any], env_id: str):
        super().__init__()
        self.pomdp = pomdp
        self.make_filter = make_filter
        self.pomdp_id = env_id
        self.params_class = pomdp.params_class

    def filter(self, params: FunctionalParams):
        return self.make_filter(self.pomdp.model(params))

    def costly_reset(self, params: FunctionalParams) -> bool:
        """The POMDP's, or the filter's ``costly_initial`` (an initialisation such as a pose fit)."""
        return bool(getattr(self.filter(params), "costly_initial", False)) or self.pomdp.costly_reset(params)

    def initial(self, key, params):
        obs, pomdp_state = self.pomdp.initial(key, params)
        belief, flat, _ = self.filter(params).functional_initial(obs)
        return flat, BeliefState(time=pomdp_state.time, pomdp=pomdp_state, belief=belief)

    def sample_noise(self, key, state: BeliefState, params):
        return self.pomdp.sample_noise(key, state.pomdp, params)

    def apply(self, state: BeliefState, action, noise, params):
        pomdp_state, belief, flat, reward, terminated, info, metrics = belief_apply(
            self.pomdp, self.filter(params), params, state.pomdp, state.belief, action, noise)
        nxt = BeliefState(time=pomdp_state.time, pomdp=pomdp_state, belief=belief)
        return flat, nxt, reward, terminated, {**info, **metrics}

    def action_space(self, params):
        return self.pomdp.action_space(params)

    def observation_space(self, params):
        f = self.filter(params)
        return box(f.observation_low, f.observation_high)


def belief_apply(pomdp: FunctionalEnv, filt: Any, params: FunctionalParams, state: Any, belief: Any, action, noise):
    """One belief-MDP step (pure JAX): the POMDP's ``apply`` under ``noise``, the filter's ``functional_step``
    with its observation, and the filter's optional ``functional_evaluate`` against the POMDP's ``info``.
    ``action`` as the env takes it (clipped again here, as ``apply`` expects). Returns (POMDP state′,
    belief′, flat observation, reward, terminated, the POMDP's info, the filter's metrics and errors).
    ``BeliefFunctionalEnv.apply`` and ``BeliefWrapper``'s compiled step are this function."""
    action = prepare_action(action, pomdp.action_space(params))
    obs, nxt, _, terminated, info = pomdp.apply(state, action, noise, params)
    belief, flat, reward, metrics = filt.functional_step(belief, action, obs)
    evaluate = getattr(filt, "functional_evaluate", None)
    errors = evaluate(belief, info) if evaluate is not None else {}
    return nxt, belief, flat, jnp.asarray(reward), terminated, info, {**metrics, **errors}


_TWINS: dict[type, FunctionalEnv] = {}


def functional_twin(cls: type, scenario: Any) -> tuple[FunctionalEnv, FunctionalParams]:
    """The functional env of class ``cls`` (one shared instance per class, so that compiled functions that
    take it as a static argument are shared) and its params for the scenario params ``scenario``."""
    env = _TWINS.get(cls)
    if env is None:
        env = _TWINS[cls] = cls()
    return env, FunctionalParams(max_steps_in_episode=scenario.max_steps, scenario=scenario)
