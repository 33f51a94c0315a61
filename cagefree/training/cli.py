"""``cagefree train``: train a learned baseline for every training seed, save each seed's policy and its
sidecar (with the learning curve of all seeds), and optionally ship seed 0 into ``baselines/``.

``--trainer jax`` (the default where the id has a functional env and a recipe in ``configs/jax/<algo>.yml``)
trains all seeds in one vmapped, jit-compiled run; ``--trainer sb3`` trains them one after another (or as Ray
tasks with ``--backend ray``) from the RL Zoo recipe in ``configs/sb3/<algo>.yml``. ``--ship`` copies seed 0
into ``cagefree/baselines/`` (what ``agents.make("ppo" | "sac", env)`` loads) and draws
``docs/learning_curves/<env name>.png``.
"""
from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from cagefree.jax_setup import MAX_THREADS, threads_argument
from cagefree.training import curves
from cagefree.training.files import sidecar_path

DEFAULT_SEEDS = (0, 1, 2)
MAX_SHIPPED_BYTES = 2**20  # the repository ships small policies only


def trainer_for(env_id: str, algo: str, recipe_path: str | None = None) -> str:
    """``jax`` where ``env_id`` has a JAX recipe for ``algo`` (it then has a functional env), else ``sb3``."""
    from cagefree.training.functional import recipe

    try:
        recipe(env_id, algo, recipe_path)
        return "jax"
    except ValueError:
        return "sb3"


def train_jax(env_id: str, algo: str, seeds: list[int], timesteps: int | None, out: Path,
              env_config: dict | None, recipe_path: str | None = None, progress: bool = True,
              backend: str = "serial") -> list[Path]:
    """Train every seed together on the functional env (``backend="ray"``: each seed as its own Ray task, for a
    cluster); returns the saved zips (seed order)."""
    if backend == "ray":
        import ray

        from cagefree.training.curves import merge_seed_sidecars

        task = ray.remote(lambda seed: train_jax(env_id, algo, [seed], timesteps, out, env_config, recipe_path,
                                                 False)[0])
        paths = [Path(p) for p in ray.get([task.remote(seed) for seed in seeds])]
        merge_seed_sidecars(paths, seeds)
        return paths
    from importlib.metadata import version

    import cagefree
    from cagefree.training import functional as fn

    made, states, curve, info = fn.train_functional(env_id, algo, seeds, timesteps, env_config, recipe_path,
                                                     progress=progress)
    common = {"env_id": env_id, "env_config": info["env_config"], "algo": algo, "trainer": "jax",
              "trainer_version": f"rejax {version('rejax')}",
              "cagefree_version": cagefree.__version__, "recipe": info["recipe"], "seeds": seeds,
              "timesteps": info["timesteps"], "train_seconds": info["train_seconds"],
              "compile_seconds": info["compile_seconds"], "seeds_trained_together": len(seeds),
              "curve": curve.__dict__, "plateau": curve.plateau(), **fn.gym_space_json(made)}
    paths = []
    for i, seed in enumerate(seeds):
        layout, arrays = fn.policy_arrays(made, states, i)
        paths.append(fn.save_policy(out / fn.policy_name(env_id, algo, seed), layout, arrays,
                                    {**common, "seed": seed}))
    return paths


def ship(path: Path, baseline_dir: Path, figure_dir: Path) -> Path:
    """Copy a trained policy (zip + sidecar) into ``baseline_dir`` as ``<env name>_<algo>[_<key>-<value>...].zip``
    (the suffix names a non-default env config) and redraw
    the env's learning-curve figure from every shipped sidecar of that env."""
    from cagefree.baselines import variant_name

    meta = json.loads(sidecar_path(path).read_text())
    name = f"{meta['env_id'].split('/')[-1]}_{meta['algo']}{variant_name(meta.get('env_config') or {})}"
    if meta.get("trainer") == "sb3":  # ship the actor only: no torch needed to act
        from cagefree.training.functional import save_policy
        from cagefree.training.sb3 import policy_arrays

        layout, arrays = policy_arrays(path)
        keep = {k: v for k, v in meta.items() if k not in ("sha256", "policy")}
        path = save_policy(path.with_name(path.stem + "_actor"), layout, arrays, {**keep, "exported_from": path.name})
    if path.stat().st_size > MAX_SHIPPED_BYTES:
        raise ValueError(f"{path} has {path.stat().st_size} bytes; a shipped policy may have at most "
                         f"{MAX_SHIPPED_BYTES} (use a smaller network)")
    baseline_dir.mkdir(parents=True, exist_ok=True)
    target = baseline_dir / f"{name}.zip"
    shutil.copyfile(path, target)
    shutil.copyfile(sidecar_path(path), sidecar_path(target))
    shipped = sorted(baseline_dir.glob(f"{meta['env_id'].split('/')[-1]}_*.json"))
    curves.plot(meta["env_id"], [json.loads(p.read_text()) for p in shipped],
                figure_dir / f"{meta['env_id'].split('/')[-1]}.png")
    return target


def main(argv: list[str] | None = None) -> int:
    from cagefree.baselines import BASELINE_DIR
    from cagefree.training.sb3 import ALGORITHMS

    parser = argparse.ArgumentParser(prog="cagefree train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", required=True, help="a registered env id (cagefree/<name>-v0 or your own)")
    parser.add_argument("--algo", choices=ALGORITHMS, default="ppo")
    parser.add_argument("--trainer", choices=("auto", "jax", "sb3"), default="auto",
                        help="auto: jax where the id has a JAX recipe, else sb3")
    parser.add_argument("--seeds", type=int, nargs="+", default=list(DEFAULT_SEEDS))
    parser.add_argument("--timesteps", type=int, default=None, help="env steps per seed (default: the recipe's)")
    parser.add_argument("--out", default="models", help="folder for every seed's .zip and .json")
    parser.add_argument("--env-config", default=None, help='JSON env config, e.g. \'{"kl": 32.02}\'')
    parser.add_argument("--hyperparams", default=None,
                        help="a recipe YAML keyed by env id (default: configs/<trainer>/<algo>.yml)")
    parser.add_argument("--backend", choices=("serial", "ray"), default="serial",
                        help="serial: jax trains the seeds together (vmap), sb3 one after another; ray: a Ray task "
                             "per seed")
    parser.add_argument("--threads", type=threads_argument, default=1,
                        help=f"sb3 trainer: torch (and XLA) threads, 1..{MAX_THREADS}")
    parser.add_argument("--ship", action="store_true",
                        help=f"copy seed {DEFAULT_SEEDS[0]}'s policy into {BASELINE_DIR} and draw its learning curve")
    parser.add_argument("--figures", default="docs/learning_curves", help="with --ship: folder of the curve PNGs")
    parser.add_argument("--baselines", default=str(BASELINE_DIR), help="with --ship: the shipped-policy folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
        parser.error(f"--seeds must be distinct integers >= 0, got {args.seeds}")
    if args.ship and DEFAULT_SEEDS[0] not in args.seeds:
        parser.error(f"--ship ships seed {DEFAULT_SEEDS[0]}: include it in --seeds, got {args.seeds}")
    if args.timesteps is not None and args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    env_config: dict[str, Any] | None = None
    if args.env_config:
        try:
            env_config = json.loads(args.env_config)
        except ValueError as exc:
            parser.error(f"--env-config is not JSON ({exc}): {args.env_config!r}")
        if not isinstance(env_config, dict):
            parser.error(f"--env-config must be a JSON object, got {args.env_config!r}")
    trainer = trainer_for(args.env, args.algo, args.hyperparams) if args.trainer == "auto" else args.trainer
    out = Path(args.out)
    try:
        if trainer == "jax":
            paths = train_jax(args.env, args.algo, args.seeds, args.timesteps, out, env_config, args.hyperparams,
                              progress=not args.no_progress, backend=args.backend)
        else:
            from cagefree.training.sb3 import train_seeds

            paths = train_seeds(args.env, args.algo, args.seeds, args.timesteps, out, env_config, args.hyperparams,
                                args.threads, args.backend, progress=not args.no_progress)
    except (ValueError, FileNotFoundError) as exc:
        parser.error(str(exc))
    for path in paths:
        print(f"saved {path}")
    if args.ship:
        print(f"shipped {ship(paths[args.seeds.index(DEFAULT_SEEDS[0])], Path(args.baselines), Path(args.figures))}")
    return 0
