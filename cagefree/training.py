"""Train Stable-Baselines3 baselines on cagefree envs with RL-Zoo-style YAML hyper-parameters.

``configs/sb3/<algo>.yml`` maps env ids to the algorithm's keyword arguments plus ``policy`` and
``n_envs`` (DummyVecEnv: on two cores subprocesses do not pay). torch and SB3 are imported lazily.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from cagefree.config import CONFIG_DIR

ALGOS = ("ppo", "sac")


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


def train(env_id: str, algo: str, timesteps: int, seed: int = 0, out: str | Path = "models",
          env_config: dict | None = None, hyperparams_path: str | Path | None = None, progress: bool = True):
    """Train ``algo`` on ``env_id`` for ``timesteps`` steps; saves ``<out>/<env name>_<algo>_seed<seed>.zip``.

    Returns (model, path).
    """
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import cagefree  # noqa: F401

    hp = hyperparameters(env_id, algo, hyperparams_path)
    policy = hp.pop("policy", "MlpPolicy")
    n_envs = int(hp.pop("n_envs", 1))
    env_kwargs = {"config": env_config} if env_config else None
    venv = make_vec_env(env_id, n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)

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
    venv.close()
    return model, path
