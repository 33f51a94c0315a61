"""Run a scenario config's experiments: every agent on the same seeds, then CSV, Markdown and PNG plots.

    python -m cagefree.benchmark --config pedestrian_crossing --episodes 30 --out results/pedestrian_crossing

Writes into ``--out``: ``episodes.csv`` (one row per run and episode), ``summary.md`` (one table per
experiment) and the scenario's PNG figures (``cagefree.reports``). Runs that several experiments share
(same agent, settings and env config) are computed once, and finished runs are cached in ``<out>/cache``
so that a rerun (for instance with an added ``--sb3`` model) only computes what is new.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import sys
from functools import partial
from pathlib import Path
from typing import Any

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")


def _run_key(run: dict[str, Any]) -> str:
    return json.dumps({"agent": run["agent"], "settings": run.get("settings") or {}, "env": run.get("env") or {}},
                      sort_keys=True)


def collect_runs(cfg: dict[str, Any], experiments: list[str] | None, max_steps: int | None,
                 extra_runs: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Experiment name -> resolved runs ``{label, agent, settings, env}`` (env = experiment env + run env)."""
    all_exps = cfg.get("experiments") or {}
    names = experiments or list(all_exps)
    unknown = [n for n in names if n not in all_exps]
    if unknown:
        raise ValueError(f"unknown experiment(s) {unknown}; the config has {sorted(all_exps)}")
    out = {}
    for name in names:
        exp = all_exps[name]
        runs = []
        for run in list(exp["runs"]) + (extra_runs if name == names[0] else []):
            env = {**(cfg.get("env") or {}), **(exp.get("env") or {}), **(run.get("env") or {})}
            if max_steps is not None:
                env["max_steps"] = max_steps
            runs.append({"label": run["label"], "agent": run["agent"], "settings": dict(run.get("settings") or {}),
                         "env": env})
        out[name] = runs
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", default="pedestrian_crossing", help="YAML path or name in configs/")
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0, help="first seed (episodes use seed, seed+1, ...)")
    parser.add_argument("--out", default=None, help="output folder (default results/<config name>)")
    parser.add_argument("--experiments", default=None, help="comma-separated subset of the config's experiments")
    parser.add_argument("--n-jobs", type=int, default=1, help="parallel processes per run")
    parser.add_argument("--max-steps", type=int, default=None, help="override the episode length (quick runs)")
    parser.add_argument("--set", action="append", default=[], metavar="AGENT.KEY=VALUE",
                        help="override an agent setting in every run of that agent, e.g. rat_ilqr.cem_iterations=2")
    parser.add_argument("--no-cache", action="store_true", help="recompute runs found in <out>/cache")
    parser.add_argument("--sb3", action="append", default=[], metavar="LABEL=PATH",
                        help="add a trained SB3 model to the first experiment, e.g. 'SB3 PPO=models/ppo.zip'")
    args = parser.parse_args(argv)

    import gymnasium as gym
    import numpy as np
    from tqdm.auto import tqdm

    from cagefree import agents, reports
    from cagefree.config import load_yaml
    from cagefree.evaluation import evaluate, run_episode

    cfg = load_yaml(args.config)
    name = Path(args.config).stem
    out = Path(args.out or f"results/{name}")
    out.mkdir(parents=True, exist_ok=True)
    extra = []
    for item in args.sb3:
        label, _, path = item.rpartition("=")
        extra.append({"label": label or "SB3", "agent": "sb3", "settings": {"path": path}})
    overrides: dict[str, dict[str, Any]] = {}
    for item in args.set:
        key, _, value = item.partition("=")
        agent_name, _, setting = key.partition(".")
        if not setting:
            parser.error(f"--set expects AGENT.KEY=VALUE, got {item!r}")
        overrides.setdefault(agent_name, {})[setting] = json.loads(value) if value[:1] in "-0123456789tfn[{" else value
    exps = collect_runs(cfg, args.experiments.split(",") if args.experiments else None, args.max_steps, extra)
    for runs in exps.values():
        for run in runs:
            run["settings"] = {**run["settings"], **overrides.get(run["agent"], {})}

    env_id = cfg["env_id"]
    unique: dict[str, dict[str, Any]] = {}
    for runs in exps.values():
        for run in runs:
            unique.setdefault(_run_key(run), run)
    results: dict[str, list[dict[str, Any]]] = {}
    cache_dir = out / "cache"  # finished runs, so an interrupted or extended benchmark resumes
    cache_dir.mkdir(exist_ok=True)
    for key, run in tqdm(unique.items(), desc="runs", file=sys.stderr):
        digest = hashlib.sha1(f"{key}|{args.episodes}|{args.seed}".encode()).hexdigest()[:16]
        cached = cache_dir / f"{digest}.json"
        if cached.exists() and not args.no_cache:
            results[key] = json.loads(cached.read_text())
            continue
        factory = partial(agents.make, run["agent"], **run["settings"])
        results[key] = evaluate(factory, env_id, args.episodes, seed=args.seed, config=run["env"],
                                n_jobs=args.n_jobs, progress=run["label"])
        cached.write_text(json.dumps(results[key]))

    rows = []
    for key, run in unique.items():
        for r in results[key]:
            scalars = {k: v for k, v in r.items() if not isinstance(v, list)}  # curves stay in the cache JSON
            rows.append({"label": run["label"], "agent": run["agent"], "settings": json.dumps(run["settings"]),
                         "env": json.dumps(run["env"]), **scalars})
    fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("label", "agent", "seed"), k))
    with open(out / "episodes.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)

    sections = [f"# Benchmark `{name}`: {args.episodes} episodes per run, seeds {args.seed}..{args.seed + args.episodes - 1}\n"]
    for exp_name, runs in exps.items():
        by_label = {run["label"]: results[_run_key(run)] for run in runs}
        sections.append(reports.summary_table(exp_name, by_label, cfg.get("summary_columns", [])))
        trajectories = None
        if exp_name in reports.TRAJECTORY_EXPERIMENTS:
            seed = int(cfg["experiments"][exp_name].get("trajectory_seed", args.seed))
            trajectories = {}
            for run in runs:
                env = gym.make(env_id, config=run["env"])
                agent = agents.make(run["agent"], env, **run["settings"])
                trajectories[run["label"]] = run_episode(agent, env, seed, record=True)
                if hasattr(env.unwrapped.model, "noise_cov"):
                    trajectories[run["label"]]["noise_cov"] = np.asarray(env.unwrapped.model.noise_cov)
                env.close()
        sections.extend(reports.plot(exp_name, by_label, out, trajectories))
    (out / "summary.md").write_text("\n".join(sections))
    print((out / "summary.md").read_text())
    print(f"wrote {out}/episodes.csv, summary.md and PNG figures", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
