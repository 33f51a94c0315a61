"""Every shipped RL baseline against a uniformly random agent on held-out seeds (Gymnasium envs).

    python scripts/evaluate_baselines.py --episodes 50 [--json results/baselines.json]

For each shipped policy (``cagefree.baselines.shipped()``, every env config): ``--episodes`` episodes from seed 1,000,000 (no
trainer ever used these), return mean ± standard error, the env's episode metrics, the margin over random in
standard errors of the difference, and the training cost from the sidecar. Prints a Markdown table.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cagefree.training.curves import Curve

HELD_OUT_SEED = 1_000_000


def summary(rows: list[dict]) -> dict[str, tuple[float, float]]:
    """Mean and standard error (``cagefree.leaderboard.mean_se``) of every numeric row entry."""
    from cagefree.leaderboard import mean_se

    stats = {k: mean_se([r[k] for r in rows]) for k in rows[0] if isinstance(rows[0][k], (int, float, bool))}
    return {k: (mean, se) for k, (mean, se, n) in stats.items() if n}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--only", default=None, help="a substring of the policy file names to evaluate")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    from cagefree.jax_setup import use_single_threaded_xla

    use_single_threaded_xla()
    import gymnasium as gym
    import torch

    torch.set_num_threads(1)
    from cagefree import agents, baselines
    from cagefree.evaluation import evaluate

    results = {}
    random_cache: dict[str, dict] = {}
    for meta, path in baselines.shipped():
        env_id, algo = meta["env_id"], meta["algo"]
        if args.only and args.only not in path.stem:
            continue
        config = meta.get("env_config") or None
        env = gym.make(env_id, config=config)
        rows = evaluate(agents.make(algo, env, path=str(path)), env_id, episodes=args.episodes, seed=HELD_OUT_SEED,
                        config=config)
        key = json.dumps([env_id, config])
        if key not in random_cache:
            random_cache[key] = summary(evaluate(agents.make("random", env), env_id, episodes=args.episodes,
                                                 seed=HELD_OUT_SEED, config=config))
        mine, rand = summary(rows), random_cache[key]
        margin = (mine["return"][0] - rand["return"][0]) / np.hypot(mine["return"][1], rand["return"][1])
        results[path.stem] = {"env_id": env_id, "algo": algo, "env_config": config or {},
                                       "metrics": mine, "random": rand, "margin_se": float(margin),
                                       "timesteps": meta["timesteps"], "seeds": meta.get("seeds"),
                                       "train_seconds": meta.get("train_seconds"), "trainer": meta.get("trainer"),
                                       "plateau": Curve(**meta["curve"]).plateau()}
        print(f"{env_id} {algo}: return {mine['return'][0]:.2f} ± {mine['return'][1]:.2f} vs random "
              f"{rand['return'][0]:.2f} ± {rand['return'][1]:.2f} ({margin:+.1f} s.e.)", flush=True)
    print(f"\n{args.episodes} held-out episodes each (seeds {HELD_OUT_SEED}+)\n")
    print("| env | algo | return (mean ± s.e.) | random | margin (s.e.) | env steps / seed | train wall (s) | plateau |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results.values():
        m, q, p = r["metrics"]["return"], r["random"]["return"], r["plateau"] or {}
        config = ", ".join(f"{k}={v}" for k, v in sorted(r["env_config"].items()))
        print(f"| {r['env_id']}{' (' + config + ')' if config else ''} | {r['algo']} | {m[0]:.2f} ± {m[1]:.2f} | {q[0]:.2f} ± {q[1]:.2f} | "
              f"{r['margin_se']:+.1f} | {r['timesteps']:,} | {r['train_seconds'] or float('nan'):.0f} | "
              f"{'yes' if p.get('reached') else 'no'} (moved {p.get('moved', float('nan')):.3g}, spread "
              f"{p.get('spread', float('nan')):.3g}) |")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
