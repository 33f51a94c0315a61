"""Planner latency and env throughput: median and p95 wall time of ``act`` after warm-up, compile time apart.

    python scripts/bench_latency.py [--steps 200] [--out results/latency.md]

Each planner acts along an episode of the env (replanning every step, as in the benchmark) so the timings
include warm starts of realistic difficulty. XLA runs single-threaded unless XLA_FLAGS is set already:
on two cores that is faster for these small problems (see README). Compile time = first ``act`` call in
this process (the persistent compilation cache makes a second process faster: run the script twice).
"""
from __future__ import annotations

import os

from cagefree.jax_setup import use_single_threaded_xla  # does not import jax

use_single_threaded_xla()

import argparse  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import cagefree  # noqa: E402,F401
from cagefree import agents  # noqa: E402

PLANNERS = {
    "cagefree/PedestrianCrossing-v0": [("ilqg", {}, 0.005), ("rat_ilqr", {}, 0.05),
                                       ("rat_ilqr", {"use_theta_max": True}, 0.05), ("pets", {}, 0.05)],
    "cagefree/RangeOnlyTrackingBelief-v0": [("sacbp", {}, 0.05), ("mcts_dpw", {}, 0.05), ("greedy", {}, 0.005)],
    "cagefree/ObjectManipulationBelief-v0": [("sacbp", {}, 0.05), ("mcts_dpw", {}, 0.15),
                                             ("position_controller", {}, 0.005)],
}
ENV_TARGETS = {"cagefree/PedestrianCrossing-v0": 20_000, "cagefree/RangeOnlyTracking-v0": 10_000,
               "cagefree/RangeOnlyTrackingBelief-v0": 2_000, "cagefree/ObjectManipulation-v0": 5_000,
               "cagefree/ObjectManipulationBelief-v0": None}  # None: reported, no target
SACBP_TARGET_COUNTS = (5, 10, 20, 40, 80)


def planner_latency(env_id: str, name: str, overrides: dict, steps: int, seed: int = 0,
                    env_config: dict | None = None) -> dict:
    env = gym.make(env_id, config=env_config) if env_config else gym.make(env_id)
    agent = agents.make(name, env, **overrides)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    start = time.perf_counter()
    agent.act(obs, info)
    compile_time = time.perf_counter() - start
    times, episode = [], 0
    while len(times) < steps:
        start = time.perf_counter()
        action = agent.act(obs, info)
        times.append(time.perf_counter() - start)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            episode += 1
            obs, info = env.reset(seed=seed + episode)
            agent.reset(seed=seed + episode)
    return {"compile": compile_time, "median": float(np.median(times)), "p95": float(np.percentile(times, 95))}


def env_throughput(env_id: str, steps: int = 20_000) -> float:
    env = gym.make(env_id, disable_env_checker=True)
    env = env.unwrapped if env_id not in cagefree.BELIEF_IDS else env  # raw envs without the order wrapper
    steps = steps if env_id not in cagefree.BELIEF_IDS else steps // 10
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]
    start = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i % 1000])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="timed act calls per planner")
    parser.add_argument("--out", default=None, help="also write the Markdown table here")
    args = parser.parse_args()
    import jax

    lines = [f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
             f"jax {jax.__version__}, XLA_FLAGS=`{os.environ.get('XLA_FLAGS', '')}`\n",
             "| env | planner | compile (s) | median (s) | p95 (s) | target (s) |", "|---|---|---|---|---|---|"]
    for env_id, planners in PLANNERS.items():
        for name, overrides, target in planners:
            r = planner_latency(env_id, name, overrides, args.steps)
            label = name + ("".join(f" {k}={v}" for k, v in overrides.items()))
            lines.append(f"| {env_id} | {label} | {r['compile']:.2f} | {r['median']:.4f} | {r['p95']:.4f} | ≤ {target} |")
            print(lines[-1], flush=True)
    lines += ["", "SACBP time per update against the number of targets (N = 10 samples):", "",
              "| targets | median (s) | p95 (s) | compile (s) |", "|---|---|---|---|"]
    for k in SACBP_TARGET_COUNTS:
        corners = [[0.0, 0.0], [20.0, 20.0]] if k >= 2 else [[0.0, 0.0]]
        r = planner_latency("cagefree/RangeOnlyTrackingBelief-v0", "sacbp", {}, max(20, args.steps // 4),
                            env_config={"num_targets": k, "group_corners": corners})
        lines.append(f"| {k} | {r['median']:.4f} | {r['p95']:.4f} | {r['compile']:.2f} |")
        print(lines[-1], flush=True)
    lines += ["", "| env | steps/s | target |", "|---|---|---|"]
    for env_id, target in ENV_TARGETS.items():
        lines.append(f"| {env_id} | {env_throughput(env_id):,.0f} | {'—' if target is None else f'≥ {target:,}'} |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
