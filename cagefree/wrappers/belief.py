"""``BeliefWrapper``: turns a POMDP env into the belief MDP its filter defines.

The observation becomes the filter's flattened belief, the reward the scenario's belief-space reward, and
``info`` gains ``belief`` (the structured belief pytree, NumPy leaves) plus the filter's per-step metrics (for
example an entropy). A filter needs the action, so this is a ``gym.Wrapper``, not an
``ObservationWrapper``. The filter is any ``cagefree.protocols.BeliefFilter``.

Fused step: where the env is a ``cagefree.protocols.FunctionalTwin`` (the cagefree POMDP envs with a belief id)
and the filter has the pure ``functional_step`` (and optionally ``functional_evaluate``), a step is ONE
compiled call (``cagefree.functional._base.belief_apply``: the env's transition under the draws the env took
from its own NumPy generators, the observation, the filter update, the reward, the belief observation and the
estimation errors) and one ``jax.device_get`` of its outputs; the env's state is read before and handed back
after (``functional_state`` / ``load_functional_state``), so the env's episode, rendering and info stay
the env's. The random stream is the env's (the same draws in the same order as its own ``step``); the truth
is stepped by the functional env in JAX's default float (float32; the class envs step theirs in float64 NumPy
or a physics engine that the functional env equals, see each scenario's functional module), so episodes
agree with the class env's ``step`` to float32 rounding, not bit for bit. ``fused=False`` (or an env or filter
without these members) steps the env and then the filter, as two calls.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import jax
import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.config import load_entry_point
from cagefree.jax_setup import ensure_jax_usable
from cagefree.protocols import BeliefFilter, FunctionalTwin, missing_members


def load_filter(spec: Any, env: gym.Env) -> BeliefFilter:
    """A filter object, or one built from ``env.unwrapped.model`` by a factory: a callable or an entry point
    string ``"module:function"`` (what the ``…Belief-v0`` registrations name, so the spec stays picklable)."""
    if isinstance(spec, str):
        spec = load_entry_point(spec, "filter")
    if isinstance(spec, Callable) and missing_members(spec, BeliefFilter):
        spec = spec(env.unwrapped.model)
    missing = missing_members(spec, BeliefFilter)
    if missing:
        raise ValueError(f"{type(spec).__name__} is not a BeliefFilter (cagefree.protocols): it lacks {missing}")
    return spec


class BeliefWrapper(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``filter``: a ``BeliefFilter``, a factory ``factory(model) -> BeliefFilter`` or its entry point string;
    None takes the env's ``filter_factory`` (what its ``…Belief-v0`` registration names too). ``fused``: step
    as one compiled call where the env is a ``FunctionalTwin`` and the filter has ``functional_initial`` /
    ``functional_step`` (the module docstring; ``self.fused`` tells whether it does), else as two calls."""

    def __init__(self, env: gym.Env, filter: Any = None, fused: bool = True):
        gym.utils.RecordConstructorArgs.__init__(self, filter=filter, fused=fused)
        gym.Wrapper.__init__(self, env)
        if filter is None:
            filter = getattr(env.unwrapped, "filter_factory", None)
            if filter is None:
                raise ValueError(f"{type(env.unwrapped).__name__} declares no filter_factory; pass filter=")
        self.filter = load_filter(filter, env)
        self.observation_space = spaces.Box(self.filter.observation_low, self.filter.observation_high,
                                            dtype=np.float32)
        self.belief = None
        self.fused = bool(fused) and isinstance(env.unwrapped, FunctionalTwin) and all(
            hasattr(self.filter, name) for name in ("functional_initial", "functional_step"))
        self._fused_steps: dict[bool, FusedStep] = {}  # per jax_enable_x64, made on the first step

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        ensure_jax_usable("BeliefWrapper")  # raise here, not in __init__: vector envs report errors in reset
        self.belief = None  # a reset that raises leaves the wrapper needing a reset
        obs, info = self.env.reset(seed=seed, options=options)
        belief, belief_obs, metrics = self.filter.initial(obs)
        self.belief = belief
        return belief_obs, self._info(info, metrics)

    def step(self, action):
        if self.belief is None:
            raise RuntimeError("call reset() before step()")
        u = check_action(action, self.action_space)  # the env clips the same way
        if self.fused:
            return self._step_fused(u)
        obs, _, terminated, truncated, info = self.env.step(u)
        belief, self.belief = self.belief, None  # a filter step that raises leaves belief and env out of step
        self.belief, belief_obs, reward, metrics = self.filter.step(belief, u, obs)
        return belief_obs, float(reward), terminated, truncated, self._info(info, metrics)

    def _step_fused(self, u):
        """The fused step (module docstring): one compiled call on one packed vector, one transfer back."""
        env, x64 = self.env.unwrapped, jax.config.jax_enable_x64
        discrete = isinstance(self.action_space, spaces.Discrete)
        action = np.asarray(u, np.int32 if discrete else np.float64 if x64 else np.float32)  # JAX's default float
        noise = env.draw_noise()  # raises before anything changes (step before reset, after the end)
        belief, self.belief = self.belief, None  # a step that raises leaves the wrapper needing a reset
        inputs = (env.functional_state(), belief, action, noise)
        fused = self._fused_steps.get(x64)
        if fused is None:
            fused = self._fused_steps[x64] = FusedStep(env, self.filter, inputs)
        state, belief, flat, reward, metrics = fused(inputs)
        terminated, truncated, info = env.load_functional_state(state, u)
        self.belief = belief
        return flat, float(reward), terminated, truncated, {**info, **{k: v.item() for k, v in metrics.items()},
                                                             "belief": belief}

    def _info(self, info: dict, metrics: dict) -> dict:
        """The env's info plus the filter's metrics, its optional ``evaluate(belief, info)`` (estimation
        errors against the true state, for evaluation only) and the belief with NumPy leaves."""
        evaluate = getattr(self.filter, "evaluate", None)
        errors = evaluate(self.belief, info) if evaluate is not None else {}
        return {**info, **metrics, **errors, "belief": _numpy(self.belief)}

    def __getstate__(self) -> dict[str, Any]:
        return {**self.__dict__, "_fused_steps": {}}  # compiled: made again on the next step

    def render(self):
        """The env's frame with the current belief drawn over it (``env.unwrapped.render_belief``)."""
        draw = getattr(self.env.unwrapped, "render_belief", None)
        return draw(self.belief) if draw is not None and self.belief is not None else self.env.render()


def make_belief_env(pomdp_id: str, filter: Any, **kwargs) -> BeliefWrapper:
    """What a ``…Belief-v0`` id builds: ``BeliefWrapper(gym.make(pomdp_id, **kwargs).unwrapped, filter)``
    (``kwargs``: the POMDP env's ``config`` and ``render_mode``)."""
    return BeliefWrapper(gym.make(pomdp_id, **kwargs).unwrapped, filter)


class _Layout:
    """Where the leaves of a pytree lie in one flat vector of dtype ``packed`` (every leaf cast to it: the
    leaves are floats of at most that width, small integers and bools, all exact in it)."""

    def __init__(self, tree, packed):
        leaves, self.treedef = jax.tree_util.tree_flatten(tree)
        self.packed = np.dtype(packed)
        self.shapes = [tuple(np.shape(leaf)) for leaf in leaves]
        self.dtypes = [np.dtype(leaf.dtype) for leaf in leaves]
        sizes = [int(np.prod(shape)) for shape in self.shapes]
        self.bounds = list(zip(np.cumsum([0, *sizes[:-1]]).tolist(), np.cumsum(sizes).tolist()))

    def pack(self, tree, xp=np):
        """The leaves of ``tree`` (this layout's structure) as one vector."""
        leaves = self.treedef.flatten_up_to(tree)
        if xp is np:
            return np.concatenate([np.ravel(leaf) for leaf in leaves], dtype=self.packed, casting="unsafe")
        return xp.concatenate([xp.ravel(xp.asarray(leaf)).astype(self.packed) for leaf in leaves])

    def unpack(self, vector, xp=np):
        """The pytree back from a vector (NumPy: views of it where the dtype is ``packed``)."""
        leaves = [vector[a:b].reshape(shape) for (a, b), shape in zip(self.bounds, self.shapes)]
        leaves = [leaf if dtype == self.packed else leaf.astype(dtype) for leaf, dtype in zip(leaves, self.dtypes)]
        return self.treedef.unflatten(leaves)


class FusedStep:
    """``belief_apply`` of an env's functional twin and a filter as one compiled call: (the env's state, the
    belief, the action, the draws) packed into one vector on the host, unpacked inside the call; its outputs
    (state′, belief′, flat observation, reward, metrics) packed into one vector and brought back with one
    transfer (every leaf as its own array cost a transfer each, which was most of a step). The jitted function
    is shared (``shared_jit``) by the wrappers with equal (twin, params, filter, layout)."""

    def __init__(self, env, filt, example):
        from cagefree.jax_setup import shared_jit

        pomdp, params = env.functional_twin()
        floats = [np.dtype(leaf.dtype) for leaf in jax.tree_util.tree_leaves(example)
                  if np.issubdtype(leaf.dtype, np.floating)]
        packed = np.result_type(np.float32, *floats)
        self.inputs = _Layout(example, packed)
        shapes = jax.eval_shape(lambda *a: _fused_belief_step(pomdp, filt, params, *a), *example)
        self.outputs = _Layout(shapes, packed)
        self._call = shared_jit(_packed_belief_step, pomdp, filt, params, _Key(self.inputs), _Key(self.outputs))

    def __call__(self, inputs):
        return self.outputs.unpack(np.asarray(self._call(self.inputs.pack(inputs))))


class _Key:
    """A layout as a hashable static argument (equal layouts share the compiled function)."""

    def __init__(self, layout: _Layout):
        self.layout = layout
        self._key = (layout.treedef, tuple(layout.shapes), tuple(layout.dtypes), layout.packed)

    def __hash__(self):
        return hash(self._key)

    def __eq__(self, other):
        return isinstance(other, _Key) and self._key == other._key


def _fused_belief_step(pomdp, filt, params, state, belief, action, noise):
    from cagefree.functional._base import belief_apply  # gymnax and flax load with the first fused step

    nxt, belief, flat, reward, _, _, metrics = belief_apply(pomdp, filt, params, state, belief, action, noise)
    return nxt, belief, flat, reward, metrics


def _packed_belief_step(pomdp, filt, params, inputs: _Key, outputs: _Key, vector):
    import jax.numpy as jnp

    out = _fused_belief_step(pomdp, filt, params, *inputs.layout.unpack(vector, jnp))
    return outputs.layout.pack(out, jnp)


def _numpy(belief):
    """The belief pytree with NumPy leaves (what ``info`` carries)."""
    return jax.tree_util.tree_map(np.asarray, belief)

