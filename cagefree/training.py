"""Train Stable-Baselines3 baselines on cagefree envs with RL Zoo hyper-parameter files.

``configs/sb3/<algo>.yml`` is an RL Zoo ``--conf-file``: env id -> ``n_timesteps``, ``policy``, ``n_envs``
(DummyVecEnv here: on two cores subprocesses do not pay), ``policy_kwargs`` (RL Zoo's string
``"dict(net_arch=[64, 64])"``, parsed here as literals only) and the algorithm's keyword arguments.
``train`` saves ``<name>.zip`` and a sidecar ``<name>.json`` (env_id, env_config, algo, timesteps, seed and,
with ``normalize`` observations, VecNormalize's final ``observation_normalization`` statistics) that
``cagefree.benchmark --sb3`` and ``SB3Agent.load`` read. torch and SB3 are imported lazily.
"""
from __future__ import annotations

import ast
import json
from pathlib import Path
from typing import Any

from cagefree.config import CONFIG_DIR

ALGOS = ("ppo", "sac")


def sidecar_path(model_path: str | Path) -> Path:
    """The metadata file ``train`` writes next to a model: ``<name>.json``."""
    return Path(model_path).with_suffix(".json")


def read_sidecar(model_path: str | Path) -> dict[str, Any]:
    """A model's sidecar metadata ({} where it has none)."""
    path = sidecar_path(model_path)
    return json.loads(path.read_text()) if path.exists() else {}


def hyperparameters(env_id: str, algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The YAML entry of ``env_id`` in ``configs/sb3/<algo>.yml`` (or ``path``)."""
    import yaml

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    path = Path(path) if path else CONFIG_DIR / "sb3" / f"{algo}.yml"
    table = yaml.safe_load(path.read_text()) or {}
    if env_id not in table:
        raise ValueError(f"{path} has no hyper-parameters for {env_id!r}; it has {sorted(table)}")
    return dict(table[env_id])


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
          env_config: dict | None = None, hyperparams_path: str | Path | None = None, progress: bool = True):
    """Train ``algo`` on ``env_id`` for ``timesteps`` steps (default: the file's ``n_timesteps``); saves
    ``<out>/<env name>_<algo>_seed<seed>.zip`` and its sidecar ``.json``.

    Returns (model, path).
    """
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import cagefree  # noqa: F401

    hp = hyperparameters(env_id, algo, hyperparams_path)
    n_timesteps = hp.pop("n_timesteps", None)
    timesteps = int(timesteps if timesteps is not None else n_timesteps or 0)
    if timesteps < 1:
        raise ValueError(f"give timesteps or n_timesteps in the hyper-parameters of {env_id!r}")
    policy = hp.pop("policy", "MlpPolicy")
    n_envs = int(hp.pop("n_envs", 1))
    if "policy_kwargs" in hp:
        hp["policy_kwargs"] = parse_kwargs(hp["policy_kwargs"])
    env_kwargs = {"config": env_config} if env_config else None
    venv = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    normalize = hp.pop("normalize", False)
    if normalize:  # RL Zoo's VecNormalize; the observation statistics go into the sidecar (SB3Agent applies them)
        from stable_baselines3.common.vec_env import VecNormalize

        venv = VecNormalize(venv, **({} if normalize is True else parse_kwargs(normalize)))

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=timesteps, desc=f"{algo} {env_id}", unit="step", disable=not progress)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    model = getattr(sb3, algo.upper())(policy, venv, seed=seed, device="cpu", verbose=0, **hp)
    model.learn(total_timesteps=timesteps, callback=Progress())
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{env_id.split('/')[-1]}_{algo}_seed{seed}.zip"
    model.save(path)
    meta = {"env_id": env_id, "env_config": env_config or {}, "algo": algo, "timesteps": timesteps, "seed": seed}
    if getattr(venv, "norm_obs", False):
        meta["observation_normalization"] = {"mean": venv.obs_rms.mean.tolist(), "var": venv.obs_rms.var.tolist(),
                                             "clip": float(venv.clip_obs), "epsilon": float(venv.epsilon)}
    sidecar_path(path).write_text(json.dumps(meta, indent=1))
    venv.close()
    return model, path
