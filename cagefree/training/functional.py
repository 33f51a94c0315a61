"""JAX-native training on the functional envs: rejax's PPO and SAC, compiled end to end (env steps, updates
and evaluation in one ``jit``), with every training seed in one ``vmap``-ped run.

Recipes are ``configs/jax/<algo>.yml``: env id -> rejax keyword arguments plus ``total_timesteps`` (per seed),
``eval_freq`` (env steps per seed between evaluations), an optional ``env_config`` and, for PPO, an optional
``anneal_lr: true`` (the learning rate falls linearly to 0 over the whole run, as PureJaxRL's and RL Zoo's
``lin_`` schedules do; rejax itself keeps it constant). Training runs in
chunks of ``eval_freq`` steps so the learning curve has real wall-clock times and a progress bar; each
evaluation is ``eval_episodes`` deterministic episodes per seed (the policy's mean / most likely action, as
the shipped agent acts).

The trained actor is written as a framework-free MLP file (``policy_arrays`` / ``cagefree.agents.mlp_policy``):
a zip with ``policy.json`` (layout) and ``policy.npz`` (weights, observation statistics; read with
``allow_pickle=False``), plus the usual JSON sidecar (``cagefree.training.files``).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import time
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnax.environments import environment

from cagefree.config import CONFIG_DIR, check_name
from cagefree.training.curves import Curve
from cagefree.training.files import ALGORITHMS, recipe_entry, sidecar_path, space_to_json

POLICY_FORMAT = "cagefree-mlp-policy/1"
# rejax keyword arguments a recipe may set (besides total_timesteps, eval_freq and env_config)
RECIPE_KEYS = {
    "ppo": {"num_envs", "num_steps", "num_epochs", "num_minibatches", "learning_rate", "gamma", "gae_lambda",
            "clip_eps", "vf_coef", "ent_coef", "max_grad_norm", "normalize_observations", "normalize_rewards",
            "reward_normalization_discount", "agent_kwargs"},
    "sac": {"num_envs", "buffer_size", "fill_buffer", "batch_size", "learning_rate", "gamma", "polyak",
            "target_update_freq", "num_epochs", "max_grad_norm", "normalize_observations", "normalize_rewards",
            "reward_normalization_discount", "target_entropy_ratio", "agent_kwargs"},
}

RUN_KEYS = {"ppo": {"anneal_lr"}}  # recipe keys cagefree reads itself (not rejax arguments), per algorithm


class DoneEnv(environment.Environment):
    """A gymnax 1.x env (``step`` returns terminated and truncated) as rejax reads one: ``done`` =
    terminated or truncated. Everything else is the wrapped env's."""

    def __init__(self, env: environment.Environment):
        super().__init__()
        self.env = env

    @property
    def default_params(self):
        return self.env.default_params

    def step(self, key, state, action, params=None):
        obs, state, reward, terminated, truncated, info = self.env.step(key, state, action, params)
        return obs, state, reward, jnp.logical_or(terminated, truncated), info

    def reset(self, key, params=None):
        return self.env.reset(key, params)

    def action_space(self, params=None):
        return self.env.action_space(params)

    def observation_space(self, params=None):
        return self.env.observation_space(params)

    @property
    def name(self) -> str:
        return self.env.name

    @property
    def num_actions(self) -> int:
        return self.env.num_actions


def _done_env(env: Any) -> DoneEnv:
    """The ``DoneEnv`` under rejax's observation wrapper (if any)."""
    while not isinstance(env, DoneEnv):
        env = env.env
    return env


class BatchedResets:
    """rejax mixin: where the env's reset is costly (``env.costly_reset``: a pose fit, a simulated population),
    the vectorised step resets only the envs whose episode ended (``cagefree.functional.step_batch``) instead
    of gymnax's reset of every env on every step."""

    @property
    def vmap_step(self):
        from cagefree.functional.batch import default_max_resets, step_batch

        done_env = _done_env(self.env)
        max_resets = default_max_resets(done_env.env, self.env_params, self.num_envs)
        if max_resets is None:
            return super().vmap_step

        def step(keys, state, action, params):
            obs, state, reward, terminated, truncated, info = step_batch(done_env.env, keys, state, action, params,
                                                                        max_resets)
            return obs.astype(jnp.float32), state, reward, jnp.logical_or(terminated, truncated), info

        return step


def recipe(env_id: str, algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The recipe of ``env_id`` in ``configs/jax/<algo>.yml`` (or ``path``), validated: ValueError naming
    the ids that have one, or the unknown key and the allowed ones."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    entry = recipe_entry(env_id, algo, CONFIG_DIR / "jax", path)
    allowed = RECIPE_KEYS[algo] | {"total_timesteps", "eval_freq", "env_config"} | RUN_KEYS.get(algo, set())
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise ValueError(f"{path}: unknown {algo} recipe key(s) {unknown} for {env_id!r}; allowed: {sorted(allowed)}")
    if not isinstance(entry.get("anneal_lr", False), bool):
        raise ValueError(f"{path}: {env_id} anneal_lr must be true or false, got {entry['anneal_lr']!r}")
    for key in ("total_timesteps", "eval_freq"):
        if not (isinstance(entry.get(key), int) and entry[key] >= 1):
            raise ValueError(f"{path}: {env_id} {key} must be an integer >= 1, got {entry.get(key)!r}")
    return entry


def _mode(actor, params, obs):
    """The deterministic action of a rejax actor on a batch of (normalised) observations: the Gaussian mean
    clipped into the box, the tanh-squashed mean scaled into it (SAC), or the most likely discrete action."""
    from rejax.networks import DiscretePolicy, GaussianPolicy

    dist_mode = actor.apply(params, obs, method=lambda m, o: m._action_dist(o).mode())
    if isinstance(actor, DiscretePolicy):
        return dist_mode
    low, high = (jnp.asarray(b, jnp.float32) for b in actor.action_range)
    if isinstance(actor, GaussianPolicy):
        return jnp.clip(dist_mode, low, high)
    return (high + low) / 2 + jnp.tanh(dist_mode) * (high - low) / 2


def _evaluator(episodes: int):
    """rejax ``eval_callback``: deterministic episodes -> (lengths, returns), each of shape (episodes,)."""
    from rejax.evaluate import evaluate

    def callback(algo, ts, rng):
        def act(obs, _rng):
            if algo.normalize_observations:
                obs = algo.normalize_obs(ts.obs_rms_state, obs)
            return _mode(algo.actor, ts.actor_ts.params, obs[None])[0]

        return evaluate(act, rng, algo.env, algo.env_params, episodes, algo.env_params.max_steps_in_episode)

    return callback


class AnnealedLearningRate:
    """rejax PPO mixin: Adam's learning rate falls linearly from ``learning_rate`` to 0 over
    ``lr_decay_updates`` optimiser updates (a class attribute: ``build`` makes one subclass per run, since
    training runs in chunks of ``eval_freq`` steps and rejax's ``total_timesteps`` is one chunk)."""

    lr_decay_updates: int = 1

    def initialize_network_params(self, rng):
        import optax

        states = super().initialize_network_params(rng)
        schedule = optax.linear_schedule(self.learning_rate, 0.0, self.lr_decay_updates)
        tx = optax.chain(optax.clip(self.max_grad_norm), optax.adam(learning_rate=schedule))
        return {name: type(ts).create(apply_fn=(), params=ts.params, tx=tx) for name, ts in states.items()}

    initialize_network_params._rejax_registered_init = True  # rejax's register_init marker


def ppo_updates(entry: Mapping[str, Any], total_timesteps: int) -> int:
    """Adam updates of a rejax PPO run of ``total_timesteps`` per seed, trained in ``eval_freq`` chunks
    (each ``ceil(eval_freq / (num_envs * num_steps))`` iterations of ``num_epochs * num_minibatches``)."""
    from rejax import PPO

    defaults = {f.name: f.default for f in dataclasses.fields(PPO)}
    get = lambda key: entry.get(key, defaults[key])  # noqa: E731
    chunks = -(-total_timesteps // entry["eval_freq"])
    iterations = -(-entry["eval_freq"] // (get("num_envs") * get("num_steps")))
    return chunks * iterations * get("num_epochs") * get("num_minibatches")


def build(env_id: str, algo: str, entry: Mapping[str, Any], env_config: Mapping[str, Any] | None = None,
          eval_episodes: int = 32, total_timesteps: int | None = None):
    """The rejax algorithm object of a recipe entry on the functional env of ``env_id``; ``total_timesteps``
    (per seed, default the recipe's) sets the length of an ``anneal_lr`` schedule."""
    from cagefree import functional

    ppo, sac = _algorithms()
    if algo == "ppo" and entry.get("anneal_lr", False):
        updates = ppo_updates(entry, int(total_timesteps or entry["total_timesteps"]))
        ppo = type("PPO", (AnnealedLearningRate, ppo), {"lr_decay_updates": updates})
    config = {**(entry.get("env_config") or {}), **(env_config or {})}
    env, params = functional.make(env_id, config)
    kwargs = {k: v for k, v in entry.items() if k in RECIPE_KEYS[algo]}
    agent_kwargs = dict(kwargs.pop("agent_kwargs", None) or {})
    if algo == "sac" and "hidden_layer_sizes" in agent_kwargs:  # rejax's SAC reads the sizes at the top level
        kwargs["hidden_layer_sizes"] = tuple(agent_kwargs.pop("hidden_layer_sizes"))
    cls = {"ppo": ppo, "sac": sac}[algo]
    made = cls.create(env=DoneEnv(env), env_params=params, agent_kwargs=agent_kwargs,
                      total_timesteps=entry["eval_freq"], eval_freq=entry["eval_freq"],
                      skip_initial_evaluation=True, **kwargs)
    return made.replace(eval_callback=_evaluator(eval_episodes)), config


@functools.lru_cache(maxsize=None)
def _algorithms():
    import rejax

    return (type("PPO", (BatchedResets, rejax.PPO), {}), type("SAC", (BatchedResets, rejax.SAC), {}))


def train_functional(env_id: str, algo: str, seeds: Sequence[int] = (0, 1, 2), timesteps: int | None = None,
                     env_config: Mapping[str, Any] | None = None, recipe_path: str | Path | None = None,
                     eval_episodes: int = 32, progress: bool = True):
    """Train ``algo`` on the functional env of ``env_id`` for every seed at once (one vmapped run).

    ``timesteps``: env steps per seed (default: the recipe's ``total_timesteps``), rounded up to whole
    evaluation periods. Returns ``(algo, states, curve, info)``: the rejax algorithm, the final train states
    (a pytree with a leading seed axis), the ``Curve`` and ``{"compile_seconds", "train_seconds",
    "timesteps", "env_config", "recipe"}``.
    """
    from tqdm.auto import tqdm

    entry = recipe(env_id, algo, recipe_path)
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"seeds must be distinct integers >= 0, got {seeds}")
    total = int(timesteps if timesteps is not None else entry["total_timesteps"])
    if total < 1:
        raise ValueError(f"timesteps must be >= 1, got {timesteps!r}")
    if not (isinstance(eval_episodes, int) and 1 <= eval_episodes <= 10_000):
        raise ValueError(f"eval_episodes must be an integer in [1, 10000], got {eval_episodes!r}")
    made, config = build(env_id, algo, entry, env_config, eval_episodes, total)
    chunk = entry["eval_freq"]
    chunks = -(-total // chunk)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    start = time.perf_counter()
    init = jax.jit(jax.vmap(made.init_state)).lower(keys).compile()
    train_chunk = jax.vmap(lambda ts: made.train(train_state=ts))
    states = init(keys)
    after = jax.eval_shape(train_chunk, states)[0]  # rejax starts some statistics as ints: cast them once
    states = jax.tree.map(lambda x, s: x.astype(s.dtype), states, after)
    run = jax.jit(train_chunk).lower(states).compile()
    evaluate0 = jax.jit(jax.vmap(lambda ts: made.eval_callback(made, ts, ts.rng))).lower(states).compile()
    compile_seconds = time.perf_counter() - start
    _, first = evaluate0(states)
    curve = Curve(seeds, [0], [0.0], [[float(r)] for r in np.asarray(first).mean(-1)])
    wall = 0.0
    with tqdm(total=chunks * chunk, desc=f"{algo} {env_id} x{len(seeds)} seeds", unit="step",
              disable=not progress) as bar:
        for i in range(chunks):
            tic = time.perf_counter()
            states, (_, returns) = run(states)
            returns = np.asarray(returns)  # (seeds, 1, episodes); blocks until the chunk is done
            wall += time.perf_counter() - tic
            curve.steps.append((i + 1) * chunk)
            curve.wall_seconds.append(wall)
            for row, value in zip(curve.returns, returns.reshape(len(seeds), -1).mean(-1)):
                row.append(float(value))
            bar.update(chunk)
            bar.set_postfix(ret=f"{np.mean([r[-1] for r in curve.returns]):.3g}")
    info = {"compile_seconds": compile_seconds, "train_seconds": wall, "timesteps": chunks * chunk,
            "env_config": config, "recipe": entry}
    return made, states, curve, info


def policy_arrays(made, states, index: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The actor of seed ``index`` as (layout, arrays) for ``cagefree.agents.mlp_policy.MLPPolicy``: hidden
    Dense layers ``hidden_<i>_kernel`` (in, out) / ``hidden_<i>_bias``, the head ``head_kernel`` /
    ``head_bias`` (the Gaussian mean, or the logits), and ``obs_mean`` / ``obs_var`` (zeros and ones without
    observation normalisation). ValueError if any weight is not finite (the run diverged)."""
    from rejax.networks import DiscretePolicy, GaussianPolicy

    pick = jax.tree.map(lambda x: np.asarray(x[index]), states)
    params = pick.actor_ts.params["params"]
    hidden = params["features"]
    arrays: dict[str, np.ndarray] = {}
    for i in range(len(hidden)):
        arrays[f"hidden_{i}_kernel"] = hidden[f"Dense_{i}"]["kernel"]
        arrays[f"hidden_{i}_bias"] = hidden[f"Dense_{i}"]["bias"]
    actor = made.actor
    if isinstance(actor, DiscretePolicy):
        kind, head = "categorical", params["action_logits"]
    else:
        kind = "gaussian" if isinstance(actor, GaussianPolicy) else "squashed_gaussian"
        head = params["action_mean"]
    arrays["head_kernel"], arrays["head_bias"] = head["kernel"], head["bias"]
    shape = made.env.observation_space(made.env_params).shape
    if made.normalize_observations:
        arrays["obs_mean"], arrays["obs_var"] = pick.obs_rms_state.mean, pick.obs_rms_state.var
    else:
        arrays["obs_mean"], arrays["obs_var"] = np.zeros(shape, np.float32), np.full(shape, 1.0 - 1e-8, np.float32)
    layout = {"format": POLICY_FORMAT, "kind": kind, "activation": actor.activation.__name__,
              "hidden_layers": len(hidden), "obs_epsilon": 1e-8}
    if kind != "categorical":
        layout["action_low"] = np.broadcast_to(actor.action_range[0], head["bias"].shape).tolist()
        layout["action_high"] = np.broadcast_to(actor.action_range[1], head["bias"].shape).tolist()
    arrays = {k: np.asarray(v, np.float32) for k, v in arrays.items()}
    broken = sorted(k for k, v in arrays.items() if not np.all(np.isfinite(v)))
    if broken:
        raise ValueError(f"seed index {index}: the trained weights {broken} are not finite (training diverged); "
                         "lower the learning rate or max_grad_norm in the recipe")
    return layout, arrays


def save_policy(path: str | Path, layout: Mapping[str, Any], arrays: Mapping[str, np.ndarray],
                meta: Mapping[str, Any]) -> Path:
    """Write the policy zip and its sidecar (``meta`` plus the zip's ``sha256``); returns the zip's path."""
    path = Path(path).with_suffix(".zip")
    path.parent.mkdir(parents=True, exist_ok=True)
    npz = io.BytesIO()
    np.savez(npz, **arrays)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, content in (("policy.json", json.dumps(layout).encode()), ("policy.npz", npz.getvalue())):
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))  # fixed: same weights, same bytes
            info.compress_type = zipfile.ZIP_DEFLATED
            archive.writestr(info, content)
    content = buffer.getvalue()
    tmp = path.with_suffix(".zip.tmp")
    tmp.write_bytes(content)
    tmp.replace(path)
    sidecar = {**meta, "format": POLICY_FORMAT, "sha256": hashlib.sha256(content).hexdigest()}
    tmp = sidecar_path(path).with_suffix(".json.tmp")
    tmp.write_text(json.dumps(sidecar, indent=1))
    tmp.replace(sidecar_path(path))
    return path


def gym_space_json(made) -> dict[str, Any]:
    """The observation and action spaces of the trained env as ``space_to_json`` of the Gymnasium spaces."""
    from cagefree.functional.vector import gymnasium_space

    env, params = made.env, made.env_params
    return {"observation_space": space_to_json(gymnasium_space(env.observation_space(params))),
            "action_space": space_to_json(gymnasium_space(env.action_space(params)))}


def policy_name(env_id: str, algo: str, seed: int) -> str:
    """``<env name>_<algo>_seed<seed>``: the file stem of a trained policy."""
    return f"{check_name(env_id.split('/')[-1], 'env name')}_{algo}_seed{seed}"

