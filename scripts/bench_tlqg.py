"""T-LQG's solve times and one episode per scenario (docs/agents.md#t-lqg).

    python scripts/bench_tlqg.py [--scenario tracking|manipulation|both] [--steps N] [--seed S]

For each scenario: the first act (compilation included), the offline solve (Ipopt limits 3000 iterations /
250 s CPU) from the first belief, then one episode of ``--steps`` env steps with the configured (online)
settings: wall and CPU time of every replan after the first, Ipopt's iterations and statuses, and the
scenario's metric (worst entropy, residual norm) along the way. Prints a summary per scenario.
"""
from __future__ import annotations

import argparse
import collections
import os
import time

from cagefree.jax_setup import use_single_threaded_xla

use_single_threaded_xla()

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import cagefree  # noqa: E402,F401
from cagefree import agents  # noqa: E402

SCENARIOS = {"tracking": ("cagefree/RangeOnlyTrackingBelief-v0", "worst_entropy", (50, 100, 150, 200)),
             "manipulation": ("cagefree/ObjectManipulationBelief-v0", "residual_norm", (5, 10, 15, 20))}


def _stats(values) -> str:
    v = np.asarray(values, float)
    if not v.size:
        return "n/a"
    return (f"median {np.median(v):.3f}, mean {v.mean():.3f}, p95 {np.percentile(v, 95):.3f}, "
            f"min {v.min():.3f}, max {v.max():.3f} (n = {v.size})")


def run(scenario: str, steps: int | None, seed: int) -> None:
    env_id, metric, marks = SCENARIOS[scenario]
    env = gym.make(env_id, config={"max_steps": steps} if steps else None)
    agent = agents.make("tlqg", env)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    start = time.perf_counter()
    action = agent.act(obs, info)
    first = time.perf_counter() - start
    print(f"\n== {scenario} ({env_id}), seed {seed}, load average {os.getloadavg()[0]:.1f}")
    print(f"first act (compilation + first online solve): {first:.1f} s, Ipopt {agent.last_info['ipopt_status']} "
          f"after {agent.last_info['ipopt_iterations']} iterations")
    robot, belief, _ = agent.model.split_belief_observation(obs)
    mean, cov = agent.planner.joint(robot, belief)
    guess = agent.planner.initial_guess(mean, cov)
    wall, cpu = time.perf_counter(), time.process_time()
    offline = agent.planner.solve(mean, cov, guess, offline=True)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    online = agent.planner.solve(mean, cov, guess, offline=False)
    print(f"offline solve from the first belief: {wall:.2f} s wall, {cpu:.2f} s CPU, {offline.status} after "
          f"{offline.iterations} iterations, cost {offline.cost:.4g} (online solve from there: {online.cost:.4g}, "
          f"guess: {agent.planner.plan_arrays(mean, cov, guess)[3]:.4g})")
    solve_wall, solve_cpu, iterations, statuses, kls, values = [], [], [], collections.Counter(), [], []
    other_steps = []
    obs, _, terminated, truncated, info = env.step(action)
    values.append(info[metric])
    done = terminated or truncated
    while not done:
        wall, cpu = time.perf_counter(), time.process_time()
        action = agent.act(obs, info)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        last = agent.last_info
        if "kl" in last:
            kls.append(last["kl"])
        if last["replanned"]:
            solve_wall.append(wall)
            solve_cpu.append(cpu)
            iterations.append(last["ipopt_iterations"])
            statuses[last["ipopt_status"]] += 1
        else:
            other_steps.append(wall)
        obs, _, terminated, truncated, info = env.step(action)
        values.append(info[metric])
        done = terminated or truncated
    dt = env.unwrapped.dt
    print(f"episode: {len(values)} steps, {len(solve_wall) + 1} solves ({len(solve_wall)} replans after the first)")
    print(f"  replan act time (s, wall): {_stats(solve_wall)}")
    print(f"  replan act time (s, CPU):  {_stats(solve_cpu)}")
    print(f"  other steps' act time (s, wall): {_stats(other_steps)}")
    print(f"  Ipopt iterations per replan: {_stats(iterations)}; statuses {dict(statuses)}")
    if kls:
        print(f"  symmetric KL when compared: {_stats(kls)}")
    at = {s: values[int(round(s / dt)) - 1] for s in marks if int(round(s / dt)) <= len(values)}
    print(f"  {metric}: " + ", ".join(f"t={s:g} s {v:.3f}" for s, v in at.items())
          + f", max {max(values):.3f}, final {values[-1]:.3f}")
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", choices=[*SCENARIOS, "both"], default="both")
    parser.add_argument("--steps", type=int, default=None, help="env steps per episode (default: the full episode)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for scenario in SCENARIOS if args.scenario == "both" else [args.scenario]:
        run(scenario, args.steps, args.seed)


if __name__ == "__main__":
    main()
