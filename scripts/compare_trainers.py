"""JAX-native PPO against SB3 PPO at equal wall time, on the functional env of one id.

    python scripts/compare_trainers.py --env cagefree/PedestrianCrossing-v0 --episodes 50

1. JAX PPO (``configs/jax/ppo.yml``): every seed in one vmapped run; its wall time W includes compilation.
2. SB3 PPO (``configs/sb3/ppo.yml``) on ``cagefree.functional.sb3_vec_env``, stopped after W / seeds seconds
   per seed (the same total wall time).
3. Seed 0 of each, evaluated on ``--episodes`` Gymnasium-env episodes from seed 1,000,000 (never trained on):
   return mean ± standard error. Prints a Markdown table; ``--json`` writes the numbers.
"""
from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

from cagefree.jax_setup import use_single_threaded_xla

HELD_OUT_SEED = 1_000_000


def held_out(agent, env_id: str, episodes: int) -> tuple[float, float]:
    from cagefree.evaluation import evaluate
    from cagefree.leaderboard import mean_se

    return mean_se([row["return"] for row in evaluate(agent, env_id, episodes=episodes, seed=HELD_OUT_SEED)])[:2]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="cagefree/PedestrianCrossing-v0")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--timesteps", type=int, default=None, help="JAX PPO env steps per seed (default: recipe)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args(argv)
    use_single_threaded_xla()
    import torch

    torch.set_num_threads(1)
    import gymnasium as gym

    from cagefree import agents
    from cagefree.training.cli import train_jax
    from cagefree.training.sb3 import train

    out = Path(tempfile.mkdtemp(prefix="compare_trainers_"))
    tic = time.perf_counter()
    jax_paths = train_jax(args.env, "ppo", args.seeds, args.timesteps, out / "jax", None)
    jax_wall = time.perf_counter() - tic
    jax_meta = json.loads(jax_paths[0].with_suffix(".json").read_text())
    per_seed = jax_wall / len(args.seeds)
    sb3_paths, sb3_steps = [], []
    for seed in args.seeds:
        _, path = train(args.env, "ppo", timesteps=10**9, seed=seed, out=out / "sb3", time_limit=per_seed,
                        functional=True, progress=False)
        sb3_paths.append(path)
        sb3_steps.append(json.loads(path.with_suffix(".json").read_text())["timesteps"])
    env = gym.make(args.env)
    rows = {
        "JAX PPO (rejax, functional env)": {
            "wall_seconds": jax_wall, "compile_seconds": jax_meta["compile_seconds"],
            "env_steps": jax_meta["timesteps"] * len(args.seeds),
            "steps_per_second": jax_meta["timesteps"] * len(args.seeds) / jax_meta["train_seconds"],
            "return": held_out(agents.make("ppo", env, path=str(jax_paths[0])), args.env, args.episodes)},
        "SB3 PPO (sb3_vec_env)": {
            "wall_seconds": per_seed * len(args.seeds), "compile_seconds": float("nan"),
            "env_steps": int(sum(sb3_steps)), "steps_per_second": sum(sb3_steps) / (per_seed * len(args.seeds)),
            "return": held_out(agents.make("ppo", env, path=str(sb3_paths[0])), args.env, args.episodes)},
        "random": {"wall_seconds": 0.0, "compile_seconds": float("nan"), "env_steps": 0,
                   "steps_per_second": float("nan"),
                   "return": held_out(agents.make("random", env), args.env, args.episodes)},
    }
    print(f"{args.env}, {len(args.seeds)} seeds, {platform.processor() or platform.machine()}, "
          f"held-out return of seed 0 over {args.episodes} episodes")
    print("| trainer | wall (s) | compile (s) | env steps | env steps/s | return (mean ± s.e.) |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['wall_seconds']:.0f} | {r['compile_seconds']:.0f} | {r['env_steps']:,} | "
              f"{r['steps_per_second']:,.0f} | {r['return'][0]:.1f} ± {r['return'][1]:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"env_id": args.env, "seeds": args.seeds, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
