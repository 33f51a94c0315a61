"""Train an SB3 baseline: ``python scripts/train_sb3.py --env cagefree/PedestrianCrossing-v0 --algo ppo``.

Writes ``<out>/<env name>_<algo>_seed<seed>.zip`` and its ``.json`` metadata (read by ``benchmark.py --sb3``).
An env id without a recipe in the hyper-parameter file, or another bad argument, exits with status 2 before
any work.
"""
from __future__ import annotations

import argparse
import json

from cagefree.jax_setup import MAX_THREADS, threads_argument
from cagefree.training import ALGORITHMS, hyperparameters, train


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="cagefree/PedestrianCrossing-v0")
    parser.add_argument("--algo", choices=ALGORITHMS, default="ppo")
    parser.add_argument("--timesteps", type=int, default=None, help="default: n_timesteps of the hyper-parameters")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="models", help="folder for the saved .zip")
    parser.add_argument("--env-config", default=None, help='JSON env config, e.g. \'{"kl": 32.02}\'')
    parser.add_argument("--hyperparams", default=None, help="RL Zoo YAML keyed by env id (default configs/sb3/<algo>.yml)")
    parser.add_argument("--threads", type=threads_argument, default=1,
                        help=f"torch (and XLA) threads, 1..{MAX_THREADS} (default 1: fastest for these small networks)")
    args = parser.parse_args(argv)
    try:
        hyperparameters(args.env, args.algo, args.hyperparams)
    except (ValueError, FileNotFoundError) as exc:
        parser.error(str(exc))
    try:
        env_config = json.loads(args.env_config) if args.env_config else None
    except ValueError as exc:
        parser.error(f"--env-config is not JSON ({exc}): {args.env_config!r}")
    if env_config is not None and not isinstance(env_config, dict):
        parser.error(f"--env-config must be a JSON object, got {args.env_config!r}")
    if args.timesteps is not None and args.timesteps < 1:
        parser.error(f"--timesteps must be >= 1, got {args.timesteps}")
    _, path = train(args.env, args.algo, args.timesteps, args.seed, args.out, env_config, args.hyperparams,
                    threads=args.threads)
    print(f"saved {path}")


if __name__ == "__main__":
    main()
