"""Train an SB3 baseline: ``python scripts/train_sb3.py --env cagefree/PedestrianCrossing-v0 --algo ppo``.

Writes ``<out>/<env name>_<algo>_seed<seed>.zip`` and its ``.json`` metadata (read by ``benchmark.py --sb3``).
"""
import argparse
import json

from cagefree.training import ALGOS, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--env", default="cagefree/PedestrianCrossing-v0")
    parser.add_argument("--algo", choices=ALGOS, default="ppo")
    parser.add_argument("--timesteps", type=int, default=None, help="default: n_timesteps of the hyper-parameters")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="models", help="folder for the saved .zip")
    parser.add_argument("--env-config", default=None, help='JSON env config, e.g. \'{"kl": 32.02}\'')
    parser.add_argument("--hyperparams", default=None, help="RL Zoo YAML keyed by env id (default configs/sb3/<algo>.yml)")
    args = parser.parse_args()
    env_config = json.loads(args.env_config) if args.env_config else None
    _, path = train(args.env, args.algo, args.timesteps, args.seed, args.out, env_config, args.hyperparams)
    print(f"saved {path}")


if __name__ == "__main__":
    main()
