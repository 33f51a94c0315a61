"""Train Stable-Baselines3 baselines on cagefree envs with RL Zoo hyper-parameter files.

``configs/sb3/<algo>.yml`` is an RL Zoo ``--conf-file``: env id -> ``n_timesteps``, ``policy``, ``n_envs``
(DummyVecEnv here: on two cores subprocesses do not pay), ``policy_kwargs`` (RL Zoo's string
``"dict(net_arch=[64, 64])"``, parsed here as literals only) and the algorithm's keyword arguments.
``train`` saves ``<name>.zip`` and a sidecar ``<name>.json`` (env_id, env_config, algo, policy, timesteps,
seed, the zip's ``sha256``, the model's ``observation_space`` and ``action_space`` (``space_to_json``) and,
with ``normalize`` observations, VecNormalize's final ``observation_normalization`` statistics) that
``cagefree.benchmark --sb3`` and ``SB3Agent.load`` read; ``verify_model`` checks a zip against its sidecar's
(or a given) sha256. torch and SB3 are imported lazily.
"""
from __future__ import annotations

import ast
import hashlib
import json
import time
import warnings
from pathlib import Path
from typing import Any


from cagefree.config import CONFIG_DIR
from cagefree.jax_setup import check_threads
from cagefree.training.files import ALGORITHMS, recipe_entry, sidecar_path, space_to_json

EVAL_SEED_OFFSET = 10_000  # evaluation envs during training: seeds never used by the training envs


def hyperparameters(env_id: str, algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The YAML entry of ``env_id`` in ``configs/sb3/<algo>.yml`` (or ``path``); ValueError naming the ids
    that have one if ``env_id`` has none, FileNotFoundError if ``path`` does not exist."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    return recipe_entry(env_id, algo, CONFIG_DIR / "sb3", path)


def recipe_env_config(env_kwargs: Any, env_id: str) -> dict[str, Any]:
    """The env config of RL Zoo's ``env_kwargs`` entry (``{config: {...}}``: what ``gym.make(id, config=...)``
    takes); ValueError for anything else."""
    if env_kwargs is None:
        return {}
    if isinstance(env_kwargs, str):
        env_kwargs = parse_kwargs(env_kwargs)
    if not (isinstance(env_kwargs, dict) and set(env_kwargs) <= {"config"} and isinstance(env_kwargs.get("config", {}), dict)):
        raise ValueError(f"the env_kwargs of {env_id!r} must be {{config: {{...}}}}, got {env_kwargs!r}")
    return dict(env_kwargs.get("config", {}))


def parse_kwargs(text: str | dict) -> dict[str, Any]:
    """RL Zoo's ``"dict(key=literal, ...)"`` or ``"{'key': literal}"`` (or a dict) -> dict; anything but
    literals raises ValueError."""
    if isinstance(text, dict):
        return dict(text)
    if text.lstrip().startswith("{"):
        value = ast.literal_eval(text)
        if not isinstance(value, dict):
            raise ValueError(f"expected a dict literal, got {text!r}")
        return value
    call = ast.parse(text, mode="eval").body
    if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "dict"
            and not call.args and all(kw.arg for kw in call.keywords)):
        raise ValueError(f"expected dict(key=value, ...), got {text!r}")
    try:
        return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    except ValueError as exc:
        raise ValueError(f"only literal values are supported in {text!r}") from exc


def train(env_id: str, algo: str, timesteps: int | None = None, seed: int = 0, out: str | Path = "models",
          env_config: dict | None = None, hyperparams_path: str | Path | None = None, progress: bool = True,
          threads: int | None = 1, eval_every: int | None = None, eval_episodes: int = 5,
          functional: bool | None = None, time_limit: float | None = None):
    """Train ``algo`` on ``env_id`` for ``timesteps`` steps (default: the file's ``n_timesteps``); saves
    ``<out>/<env name>_<algo>_seed<seed>.zip`` and its sidecar ``.json``.

    ``threads``: torch's intra-op threads while training (``torch.set_num_threads``, restored afterwards; None
    leaves torch's default, which on few cores is far slower for these small networks); with 1, XLA is also
    made single-threaded (``use_single_threaded_xla``) if JAX has not started yet. Bad arguments and an env id
    without a recipe raise ValueError before anything is built.

    ``eval_every``: env steps between evaluations of ``eval_episodes`` deterministic episodes on an env seeded
    ``EVAL_SEED_OFFSET + seed`` (and once before training); the curve goes into the sidecar (``curve``), and
    ``train_seconds`` excludes the evaluations. ``functional``: train on ``cagefree.functional.sb3_vec_env``
    (one compiled step for all envs; None: wherever the id has a functional env). ``time_limit``: stop after
    this many seconds of training (evaluations excluded), for comparisons at equal wall time.

    Returns (model, path).
    """
    hp = hyperparameters(env_id, algo, hyperparams_path)
    if threads is not None:
        check_threads(threads)
    n_timesteps = hp.pop("n_timesteps", None)
    env_config = {**recipe_env_config(hp.pop("env_kwargs", None), env_id), **(env_config or {})} or None
    timesteps = int(timesteps if timesteps is not None else n_timesteps or 0)
    if timesteps < 1:
        raise ValueError(f"give timesteps >= 1 or n_timesteps in the hyper-parameters of {env_id!r}")
    if threads == 1:
        from cagefree.jax_setup import _jax_backends_initialised, use_single_threaded_xla

        if not _jax_backends_initialised():
            use_single_threaded_xla()
    import torch

    previous = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        return _train(env_id, algo, hp, timesteps, seed, Path(out), env_config, progress, eval_every, eval_episodes,
                      functional, time_limit)
    finally:
        torch.set_num_threads(previous)


def _train(env_id: str, algo: str, hp: dict[str, Any], timesteps: int, seed: int, out: Path,
           env_config: dict | None, progress: bool, eval_every: int | None = None, eval_episodes: int = 5,
           functional: bool | None = None, time_limit: float | None = None):
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
    from stable_baselines3.common.env_util import make_vec_env

    import cagefree  # noqa: F401

    policy = hp.pop("policy", "MlpPolicy")
    n_envs = int(hp.pop("n_envs", 1))
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = parse_kwargs(hp["policy_kwargs"])
    env_kwargs = {"config": env_config} if env_config else None
    from cagefree import functional as fenv

    if functional is None:
        functional = env_id in fenv.ids()
    if functional:
        venv = fenv.sb3_vec_env(env_id, n_envs, seed, env_config)
    else:
        venv = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    normalize = hp.pop("normalize", False)
    if normalize:  # RL Zoo's VecNormalize; the observation statistics go into the sidecar (SB3Agent applies them)
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, **({} if normalize is True else parse_kwargs(normalize)))

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=timesteps, desc=f"{algo} {env_id}", unit="step", disable=not progress)
            self.started = time.perf_counter()

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            spent = time.perf_counter() - self.started - (timed.eval_seconds if eval_every else 0.0)
            return time_limit is None or spent < time_limit

        def _on_training_end(self) -> None:
            self.bar.close()

    class TimedEval(EvalCallback):
        """SB3's EvalCallback, recording (env steps, training wall time without evaluations, mean return) at each
        evaluation and once before training."""

        def _on_training_start(self) -> None:
            self.start, self.eval_seconds, self.record = time.perf_counter(), 0.0, []
            self._evaluate(force=True)

        def _evaluate(self, force: bool = False) -> bool:
            tic = time.perf_counter()
            wall = tic - self.start - self.eval_seconds
            saved = self.n_calls
            if force:
                self.n_calls = self.eval_freq
            result = EvalCallback._on_step(self)
            self.n_calls = saved
            self.record.append((0 if force else int(self.num_timesteps), wall, float(self.last_mean_reward)))
            self.eval_seconds += time.perf_counter() - tic
            return result

        def _on_step(self) -> bool:
            if self.n_calls % self.eval_freq == 0:
                return self._evaluate()
            return True

    callbacks = [Progress()]
    if eval_every:
        eval_env = make_vec_env(env_id, n_envs=1, seed=EVAL_SEED_OFFSET + seed, env_kwargs=env_kwargs)
        if normalize:
            eval_env = VecNormalize(eval_env, training=False, norm_reward=False,
                                    **({} if normalize is True else parse_kwargs(normalize)))
        timed = TimedEval(eval_env, n_eval_episodes=eval_episodes, eval_freq=max(1, eval_every // n_envs),
                          deterministic=True, verbose=0)
        callbacks.append(timed)
    model = getattr(sb3, algo.upper())(policy, venv, seed=seed, device="cpu", verbose=0, **hp)
    started = time.perf_counter()
    with warnings.catch_warnings():  # evaluation on the Gymnasium env while training on the functional one
        warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
        model.learn(total_timesteps=timesteps, callback=callbacks)
    train_seconds = time.perf_counter() - started - (timed.eval_seconds if eval_every else 0.0)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{env_id.split('/')[-1]}_{algo}_seed{seed}.zip"
    model.save(path)
    meta = {"env_id": env_id, "env_config": env_config or {}, "algo": algo, "policy": policy,
            "timesteps": int(model.num_timesteps), "seed": seed, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "trainer": "sb3", "train_seconds": train_seconds}
    if eval_every:
        steps, walls, returns = (list(column) for column in zip(*timed.record))
        meta["curve"] = {"seeds": [seed], "steps": steps, "wall_seconds": walls, "returns": [returns]}
    for key in ("observation_space", "action_space"):
        spec = space_to_json(getattr(model, key))
        if spec is not None:
            meta[key] = spec
    if getattr(venv, "norm_obs", False):
        meta["observation_normalization"] = {"mean": venv.obs_rms.mean.tolist(), "var": venv.obs_rms.var.tolist(),
                                             "clip": float(venv.clip_obs), "epsilon": float(venv.epsilon)}
    sidecar_path(path).write_text(json.dumps(meta, indent=1))
    venv.close()
    return model, path


def train_seeds(env_id: str, algo: str, seeds: list[int], timesteps: int | None, out: str | Path,
                env_config: dict | None = None, hyperparams_path: str | Path | None = None, threads: int | None = 1,
                backend: str = "serial", progress: bool = True, evaluations: int = 20) -> list[Path]:
    """``train`` for every seed (one after another, or as Ray tasks with ``backend="ray"``), each evaluated
    ``evaluations`` times; every sidecar then holds the curve of all seeds (``curve``) and the seed-0
    conventions of the JAX trainer (``seeds``, ``train_seconds`` summed). Returns the zips in seed order."""
    if backend not in ("serial", "ray"):
        raise ValueError(f"backend must be 'serial' or 'ray', got {backend!r}")
    hp = hyperparameters(env_id, algo, hyperparams_path)
    total = int(timesteps if timesteps is not None else hp.get("n_timesteps") or 0)
    if total < 1:
        raise ValueError(f"give timesteps >= 1 or n_timesteps in the hyper-parameters of {env_id!r}")
    kwargs = dict(timesteps=total, out=out, env_config=env_config, hyperparams_path=hyperparams_path,
                  progress=progress and backend == "serial", threads=threads,
                  eval_every=max(1, total // evaluations))
    if backend == "ray":
        import ray

        task = ray.remote(lambda seed: train(env_id, algo, seed=seed, **kwargs)[1])
        paths = ray.get([task.remote(seed) for seed in seeds])
    else:
        paths = [train(env_id, algo, seed=seed, **kwargs)[1] for seed in seeds]
    from cagefree.training.curves import merge_seed_sidecars

    merge_seed_sidecars(paths, seeds)
    return [Path(p) for p in paths]


def policy_arrays(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """A trained SB3 PPO or SAC ``MlpPolicy`` (tanh or ReLU; PPO: Box or Discrete actions, SAC: Box) as the
    framework-free policy file of ``cagefree.agents.MLPPolicy`` (layout, arrays): the actor's Linear layers and
    its action head (PPO: the Gaussian mean or the logits; SAC: the mean before the tanh squashing into the
    box, as SB3's deterministic action). Value networks, critics and optimizer states are left out: the file
    only acts. ValueError for any other model, and for one trained with VecNormalize observations (SB3 clips
    those, MLPPolicy does not)."""
    import gymnasium as gym
    import numpy as np

    from cagefree.agents.sb3 import SB3Agent
    from cagefree.training.files import read_sidecar

    meta = read_sidecar(path)
    agent = SB3Agent.load(path)
    policy = agent.policy.policy
    algo = meta.get("algo")
    if algo not in ("ppo", "sac") or meta.get("observation_normalization"):
        raise ValueError(f"{path}: only SB3 PPO and SAC models without observation normalisation export to a "
                         f"policy file")
    if algo == "sac":  # the actor: latent_pi (Linear + activation)..., mu; its deterministic action is tanh(mu)
        activation_fn, hidden, head = policy.actor.activation_fn, policy.actor.latent_pi, policy.actor.mu
    else:
        activation_fn, hidden, head = policy.activation_fn, policy.mlp_extractor.policy_net, policy.action_net
    activation = {"Tanh": "tanh", "ReLU": "relu"}.get(activation_fn.__name__)
    layers = [m for m in hidden if hasattr(m, "weight")]
    if activation is None or not layers:
        raise ValueError(f"{path}: activation {activation_fn.__name__} or an empty actor is not exportable")
    arrays = {}
    for i, layer in enumerate(layers):
        arrays[f"hidden_{i}_kernel"] = layer.weight.detach().numpy().T
        arrays[f"hidden_{i}_bias"] = layer.bias.detach().numpy()
    arrays["head_kernel"] = head.weight.detach().numpy().T
    arrays["head_bias"] = head.bias.detach().numpy()
    shape = agent.observation_space.shape
    arrays["obs_mean"], arrays["obs_var"] = np.zeros(shape, np.float32), np.full(shape, 1.0 - 1e-8, np.float32)
    discrete = isinstance(agent.action_space, gym.spaces.Discrete)
    kind = "categorical" if discrete else "squashed_gaussian" if algo == "sac" else "gaussian"
    layout = {"format": "cagefree-mlp-policy/1", "kind": kind,
              "activation": activation, "hidden_layers": len(layers), "obs_epsilon": 1e-8}
    if not discrete:
        layout["action_low"] = agent.action_space.low.tolist()
        layout["action_high"] = agent.action_space.high.tolist()
    return layout, {k: np.asarray(v, np.float32) for k, v in arrays.items()}
