"""Planner latency and env throughput: median and p95 wall time of ``act`` after warm-up, compile time apart.

    cagefree latency [--steps 200] [--out results/latency.md] [--sections crowd ...]
    python scripts/bench_latency.py ...        # the same (a thin wrapper)

``--sections`` picks the tables (default: all): ``planners``, ``sacbp``, ``envs`` (the earlier scenarios),
``crowd-planners``, ``crowd-scaling``, ``crowd-envs``, ``crowd-predictors`` (crowd navigation; ``crowd`` = all
four; the last times the pedestrian predictors' ``sample`` alone),
``communication`` (motion communication: planners, the first-lap initialisation, envs), ``highway`` (the
highway-env adapter: iLQG, RAT iLQR, PETS, envs), ``throughput`` (the functional envs against the class envs:
``cagefree.functional``, the Gymnasium vector adapters, raw ``jit(scan(vmap(step)))``), ``belief-envs`` (each
belief id stepped one env at a time, the fused step against ``BeliefWrapper(fused=False)``, wall and CPU
time per step, see ``belief_env_rows``). The crowd
ETH/HOTEL/UNIV rows replay the ETH/UCY files under ``--data-dir`` (relative paths from the repo root) and are
skipped with a note where those files are missing.

Each planner acts along an episode of the env (replanning every step, as in the benchmark) so the timings
include warm starts of realistic difficulty. XLA runs single-threaded unless XLA_FLAGS is set already:
on two cores that is faster for these small problems (see README). The planner tables also give the median
CPU time of the process per call (``time.process_time``): on a machine shared with other jobs wall time
includes the waits for a core, CPU time does not. Compile time = first ``act`` call in
this process (the persistent compilation cache makes a second process faster: run the script twice;
``CAGEFREE_JAX_CACHE=off`` measures cold compiles). ``--compile-only``: one timed call per planner and no
env-throughput tables, for a quick look at compile times (the median/p95 columns are then one call). The
machine line gives the load average at the start and the end (compile times grow with it).
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import cagefree
from cagefree import agents  # imports JAX but creates no backend: XLA_FLAGS set in main() still apply
from cagefree.jax_setup import use_single_threaded_xla

PLANNERS = {
    "cagefree/PedestrianCrossing-v0": [("ilqg", {}, 0.005), ("rat_ilqr", {}, 0.05),
                                       ("rat_ilqr", {"use_theta_max": True}, 0.05), ("pets", {}, 0.05)],
    "cagefree/RangeOnlyTrackingBelief-v0": [("sacbp", {}, 0.05), ("mcts_dpw", {}, 0.01), ("greedy", {}, 0.005)],
    "cagefree/ObjectManipulationBelief-v0": [("sacbp", {}, 0.05), ("mcts_dpw", {}, 0.03),
                                             ("position_controller", {}, 0.005)],
}
ENV_TARGETS = {"cagefree/PedestrianCrossing-v0": 20_000, "cagefree/RangeOnlyTracking-v0": 10_000,
               "cagefree/RangeOnlyTrackingBelief-v0": 2_000, "cagefree/ObjectManipulation-v0": 5_000,
               "cagefree/ObjectManipulationBelief-v0": None}  # None: reported, no target
SACBP_TARGET_COUNTS = (5, 10, 20, 40, 80)

ROOT = Path(__file__).resolve().parents[1]  # the repo root (cagefree/..)
CROWD_ID, INTERSECTION_ID = "cagefree/CrowdNavigation-v0", "cagefree/CrowdIntersection-v0"
DEFAULT_DATA_DIR = "../shared/data/eth_ucy"  # relative to the repo root (as in configs/crowd_navigation.yaml)
# (scene, planner, overrides, target s per replan or None, time only the replanning calls[, env config])
CROWD_PLANNERS = [("univ", "rssac", {"num_samples": 30}, 0.05, False),   # UNIV: the busiest scene (36-54 present)
                  ("univ", "rssac", {"num_samples": 30}, 0.05, False, {"predictor": "learned"}),
                  ("univ", "nominal_search", {}, None, False),
                  ("univ", "bic", {}, None, False),
                  ("eth", "exhaustive_search", {}, None, True)]         # replans every dto = 0.4 s
# (env id, scene, target steps/s or None); zero actions, resets inside the timing
CROWD_ENV_TARGETS = [(CROWD_ID, "eth", 5_000), (CROWD_ID, "hotel", 5_000), (CROWD_ID, "univ", 5_000),
                     (CROWD_ID, "synthetic", None), (INTERSECTION_ID, "intersection", None)]
SCALING_PEDESTRIANS = (8, 16, 32, 64)
SCALING_SAMPLES = (10, 30, 100)
COMM_ID, COMM_BELIEF_ID = "cagefree/MotionCommunication-v0", "cagefree/MotionCommunicationBelief-v0"
COMM_PLANNERS = [("mcts_dpw", {}, 0.05), ("greedy", {}, 0.1)]  # the config's Table 2.1 settings; target s per action
COMM_ENV_TARGETS = [(COMM_ID, 10_000), (COMM_BELIEF_ID, None)]
HIGHWAY_IDS = ("cagefree/HighwayIntersection-v0", "cagefree/HighwayFast-v0")
HIGHWAY_PLANNERS = ("ilqg", "rat_ilqr", "pets")  # configs/highway.yaml settings; no targets (issue 10: reported)
# functional envs (issue 18): raw jit(scan(vmap(step))) target steps/s at N = 1,024, and ×class-env target
THROUGHPUT_TARGETS = {"cagefree/PedestrianCrossing-v0": (1_000_000, 100), "cagefree/CrowdIntersection-v0": (1_000_000, 100),
                      "cagefree/RangeOnlyTracking-v0": (300_000, 100), "cagefree/ObjectManipulation-v0": (300_000, 100),
                      "cagefree/CrowdNavigation-v0": (300_000, 100), "cagefree/MotionCommunication-v0": (300_000, 100),
                      "cagefree/RangeOnlyTrackingBelief-v0": (50_000, 20),
                      "cagefree/ObjectManipulationBelief-v0": (50_000, 20),
                      "cagefree/MotionCommunicationBelief-v0": (50_000, 20)}
THROUGHPUT_SIZES = (1, 64, 1024, 4096)
PLAIN_SCAN_LIMIT = {"cagefree/MotionCommunicationBelief-v0": 256}
"""Largest N of the plain ``vmap(env.step)`` scan per id: the motion-communication belief's scan of gymnax steps
(a first-lap fit per env per step) stopped making progress at N = 1,024 on this machine (XLA CPU, jax 0.10.2:
every thread waiting, reproduced 3 times; N = 256 runs), so its larger N run sparse resets only."""
SECTIONS = ("planners", "sacbp", "envs", "crowd-planners", "crowd-scaling", "crowd-envs", "crowd-predictors",
            "communication", "highway", "throughput", "belief-envs")
BELIEF_ENV_TARGET = 5_000  # steps/s of each belief id stepped one env at a time (issue 22), on the CPU time
CROWD_SECTIONS = ("crowd-planners", "crowd-scaling", "crowd-envs", "crowd-predictors")
# (predictor name, make() arguments, pedestrians, samples, target s per call or None): RSSAC's draw per replan
PREDICTOR_TARGETS = [("constant_velocity", {}, 64, 30, None), ("learned", {"held_out": "univ"}, 64, 30, 0.010),
                     ("learned", {"held_out": "univ"}, 64, 100, None)]


def planner_latency(env_id: str, name: str, overrides: dict, steps: int, seed: int = 0,
                    env_config: dict | None = None, replans_only: bool = False) -> dict:
    """``replans_only``: time only the calls with ``agent.last_info["replanned"]`` (planners that replan less
    often than every env step); ``steps`` of those are timed."""
    env = gym.make(env_id, config=env_config) if env_config else gym.make(env_id)
    agent = agents.make(name, env, **overrides)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    start = time.perf_counter()
    agent.act(obs, info)
    compile_time = time.perf_counter() - start
    if replans_only:  # start the replanning cycle again, on the env's first step
        agent.reset(seed=seed)
    times, cpu_times, episode = [], [], 0
    while len(times) < steps:
        start, cpu_start = time.perf_counter(), time.process_time()
        action = agent.act(obs, info)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu_start
        if not replans_only or agent.last_info.get("replanned"):
            times.append(elapsed)
            cpu_times.append(cpu)
        obs, _, term, trunc, info = env.step(action)
        if term or trunc:
            episode += 1
            obs, info = env.reset(seed=seed + episode)
            agent.reset(seed=seed + episode)
    return {"compile": compile_time, "median": float(np.median(times)), "p95": float(np.percentile(times, 95)),
            "cpu_median": float(np.median(cpu_times)), "dt": getattr(env.unwrapped, "dt", None)}


def env_throughput(env_id: str, steps: int = 20_000, config: dict | None = None, zero_actions: bool = False) -> float:
    env = gym.make(env_id, disable_env_checker=True, **({"config": config} if config else {}))
    env = env.unwrapped if env_id not in cagefree.BELIEF_IDS else env  # raw envs without the order wrapper
    steps = steps if env_id not in cagefree.BELIEF_IDS else steps // 10
    env.reset(seed=0)
    env.action_space.seed(0)
    env.step(env.action_space.sample())  # compile outside the timing (the belief filters, JAX env steps)
    env.reset(seed=0)
    if zero_actions:
        actions = [np.zeros(env.action_space.shape, env.action_space.dtype)] * 1000
    else:
        actions = [env.action_space.sample() for _ in range(1000)]
    start = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i % 1000])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def belief_env_timing(env_id: str, steps: int, fused: bool = True, seed: int = 0) -> dict:
    """One belief env stepped ``steps`` times with random actions after a compiling step and reset, resets
    included in the step that ends an episode: per-step wall and CPU (``time.process_time``) times ->
    steps/s of the median step and of the mean (resets included), wall and CPU."""
    from cagefree.wrappers.belief import BeliefWrapper

    env = gym.make(env_id, disable_env_checker=True)
    wrapper = env
    while not isinstance(wrapper, BeliefWrapper):
        wrapper = wrapper.env
    wrapper.fused = wrapper.fused and fused
    env.action_space.seed(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.reset(seed=seed)
    env.step(actions[0])  # compile outside the timing (the fused step, the filter, the first-lap fit)
    env.reset(seed=seed)
    wall, cpu, resets = np.empty(steps), np.empty(steps), 0
    for i, action in enumerate(actions):
        start, cpu_start = time.perf_counter(), time.process_time()
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            env.reset()
            resets += 1
        wall[i], cpu[i] = time.perf_counter() - start, time.process_time() - cpu_start
    return {"median": 1 / np.median(wall), "mean": steps / wall.sum(), "cpu_median": 1 / np.median(cpu),
            "cpu_mean": steps / cpu.sum(), "resets": resets}


def belief_env_rows(steps: int, repeats: int = 3) -> list[str]:
    """Each belief id one env at a time, the fused step (one compiled call per step) and the two-call path
    (``fused=False``); best of ``repeats`` runs of ``steps`` steps each (on a loaded machine the best run is
    the one least disturbed). The target applies to the fused step's CPU steps/s, resets included."""
    lines = ["", f"Belief envs, one env at a time (steps/s; {steps} steps with random actions after one compiling "
             f"step, resets included in the step that ends an episode, best of {repeats} runs; CPU = "
             "`time.process_time`):", "",
             "| env | step | median wall | median CPU | mean wall (resets incl.) | mean CPU (resets incl.) | "
             "resets | target |", "|---|---|---|---|---|---|---|---|"]
    for env_id in cagefree.BELIEF_IDS:
        for fused in (True, False):
            runs = [belief_env_timing(env_id, steps, fused) for _ in range(repeats)]
            r = {key: max(run[key] for run in runs) for key in runs[0]}
            target = f"≥ {BELIEF_ENV_TARGET:,} ({'met' if r['cpu_mean'] >= BELIEF_ENV_TARGET else 'missed'})" \
                if fused else "—"
            lines.append(f"| {env_id} | {'fused' if fused else 'two calls'} | {r['median']:,.0f} | "
                         f"{r['cpu_median']:,.0f} | {r['mean']:,.0f} | {r['cpu_mean']:,.0f} | {r['resets']} | "
                         f"{target} |")
            print(lines[-1], flush=True)
    return lines


def timed_rate(run, steps_per_call: int, min_seconds: float = 1.0, max_calls: int = 1000) -> float:
    """Steps/s of ``run()`` (one call = ``steps_per_call`` env steps), called until ``min_seconds`` passed."""
    calls, start = 0, time.perf_counter()
    while calls < max_calls and (calls == 0 or time.perf_counter() - start < min_seconds):
        run()
        calls += 1
    return calls * steps_per_call / (time.perf_counter() - start)


def functional_scan(env_id: str, config: dict | None, num_envs: int, horizon: int, max_resets: int | None = None):
    """A compiled ``jit(scan(vmap(step)))`` of ``num_envs`` envs over ``horizon`` steps with random actions:
    ``run(key) -> summed reward + summed observations`` (both consumed, so XLA cannot drop the work of an env whose
    reward is constant). ``max_resets``: ``cagefree.functional.step_batch``'s resets per round (None: gymnax's
    ``vmap(env.step)``, a reset per env per step)."""
    import jax

    from cagefree import functional

    env, params = functional.make(env_id, config)
    space = env.action_space(params)

    def run(key):
        obs, state = jax.vmap(env.reset, (0, None))(jax.random.split(key, num_envs), params)

        def body(state, k):
            ka, ks = jax.random.split(k)
            action = jax.vmap(space.sample)(jax.random.split(ka, num_envs))
            obs, state, reward, *_ = functional.step_batch(env, jax.random.split(ks, num_envs), state, action,
                                                           params, max_resets)
            return state, reward.sum() + obs.sum()

        return jax.lax.scan(body, state, jax.random.split(key, horizon))[1].sum()

    return jax.jit(run)


def throughput_rows(data_dir: Path, env_steps: int, vector_steps: int = 20, horizon: int = 100) -> list[str]:
    """The functional envs against the class envs, one row per id: class env with random actions, Gymnasium
    ``SyncVectorEnv`` of 16, ``make_vec(..., "vector_entry_point")`` at N = 1,024, raw ``jit(scan(vmap(step)))``
    at each of ``THROUGHPUT_SIZES`` (``horizon`` steps per call), compile time of the N = 1,024 scan apart."""
    import jax

    sizes = " | ".join(f"scan N={n:,}" for n in THROUGHPUT_SIZES)
    lines = ["", "Functional envs (steps/s; random actions, resets inside the timing; compile = first scan call at "
             "N = 1,024, of the sparse-reset scan for the ids whose reset is costly; the sparse-reset column is "
             "`step_batch` with the env's default `max_resets`, for those ids; the belief one's plain scan runs to "
             "N = 256 only, see PLAIN_SCAN_LIMIT):", "",
             f"| env | class env | Sync ×16 | vector_entry_point ×1,024 | {sizes} | sparse resets N=1,024 | "
             "compile (s) | best N=1,024 / class | target |",
             "|---|---|---|---|" + "---|" * len(THROUGHPUT_SIZES) + "---|---|---|---|"]
    from cagefree import functional
    from cagefree.functional.batch import default_max_resets

    notes = []
    for env_id, (target, ratio_target) in THROUGHPUT_TARGETS.items():
        if env_id not in functional.ids():
            notes.append(f"{env_id}: no functional env")
            continue
        config = None
        if env_id == CROWD_ID:
            note = missing_scene(data_dir, "eth")
            if note:
                notes.append(f"{env_id}: {note}")
                continue
            config = {"scene": "eth", "data_dir": str(data_dir)}
        base = env_throughput(env_id, env_steps, config=config)
        sync = gym.make_vec(env_id, 16, vectorization_mode="sync", **({"config": config} if config else {}))
        sync.reset(seed=0)
        sync.action_space.seed(0)
        sync_rate = timed_rate(lambda: sync.step(sync.action_space.sample()), 16, max_calls=max(1, env_steps // 160))
        venv = gym.make_vec(env_id, 1024, vectorization_mode="vector_entry_point", config=config)
        venv.reset(seed=0)
        venv.action_space.seed(0)
        actions = venv.action_space.sample()
        venv.step(actions)  # compile
        venv.step(actions)
        vector_rate = timed_rate(lambda: venv.step(actions), 1024, max_calls=vector_steps)
        env, params = functional.make(env_id, config)
        max_resets = default_max_resets(env, params, 1024)
        rates, compile_time = [], None
        for n in THROUGHPUT_SIZES:
            if n > PLAIN_SCAN_LIMIT.get(env_id, n):
                rates.append(float("nan"))
                continue
            run = functional_scan(env_id, config, n, horizon)
            start = time.perf_counter()
            run(jax.random.PRNGKey(0)).block_until_ready()
            if n == 1024:
                compile_time = time.perf_counter() - start
            keys = iter(np.asarray(jax.random.split(jax.random.PRNGKey(1), 1000)))  # NumPy: no dispatch per key
            rates.append(timed_rate(lambda: run(next(keys)).block_until_ready(), n * horizon))
        scan_1024 = rates[THROUGHPUT_SIZES.index(1024)]
        sparse = "—"
        if max_resets is not None:
            run = functional_scan(env_id, config, 1024, horizon, max_resets)
            start = time.perf_counter()
            run(jax.random.PRNGKey(0)).block_until_ready()
            compile_time = time.perf_counter() - start
            keys = iter(np.asarray(jax.random.split(jax.random.PRNGKey(2), 1000)))
            sparse_rate = timed_rate(lambda: run(next(keys)).block_until_ready(), 1024 * horizon)
            sparse, scan_1024 = f"{sparse_rate:,.0f}", sparse_rate
        met = scan_1024 >= target and scan_1024 / base >= ratio_target
        cells = " | ".join("—" if np.isnan(r) else f"{r:,.0f}" for r in rates)
        lines.append(f"| {env_id} | {base:,.0f} | {sync_rate:,.0f} | {vector_rate:,.0f} | {cells} | {sparse} | "
                     f"{compile_time:.1f} | {scan_1024 / base:,.0f}× | ≥ {target:,} and ≥ {ratio_target}× "
                     f"({'met' if met else 'missed'}) |")
        print(lines[-1], flush=True)
    return lines + ([""] + notes if notes else [])


def resolve_data_dir(data_dir: str) -> Path:
    path = Path(data_dir).expanduser()
    return path if path.is_absolute() else (ROOT / path).resolve()


def missing_scene(data_dir: Path, scene: str) -> str | None:
    """None if ``scene`` (synthetic, intersection or a data scene with its file under ``data_dir``) can run,
    else a note saying why it is skipped."""
    from cagefree.models import crowd_navigation as cn

    if scene not in cn.DATA_SCENES:
        return None
    try:
        cn.replay_path(data_dir, scene)
    except FileNotFoundError as err:
        return f"skipped {scene.upper()}: {err}"
    return None


def ring_measurements(center: np.ndarray, count: int, time_: float, radius: float = 3.0, speed: float = 1.0,
                      dto: float = 0.4):
    """``count`` pedestrians evenly on a ring of ``radius`` m around ``center``, each walking past it
    tangentially at ``speed`` m/s (alternately clockwise and anticlockwise): a full ``Measurements`` history
    (positions ``dto`` s apart, oldest first, the last one on the ring at ``time_``)."""
    from cagefree.models import crowd_navigation as cn

    angles = 2 * np.pi * np.arange(count) / count
    now = center[None, :] + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)         # (P, 2)
    sign = np.where(np.arange(count) % 2 == 0, 1.0, -1.0)[:, None]
    velocity = speed * sign * np.stack([-np.sin(angles), np.cos(angles)], axis=1)               # (P, 2)
    ago = dto * np.arange(cn.HISTORY - 1, -1, -1)                                               # oldest first
    history = now[:, None, :] - ago[None, :, None] * velocity[:, None, :]                       # (P, H, 2)
    return cn.Measurements(np.arange(count, dtype=np.float64), history,
                           np.full(count, cn.HISTORY, dtype=np.int64), float(time_))


def rssac_scaling(pedestrians: int, samples: int, calls: int, seed: int = 0) -> dict:
    """RSSAC's time per replan with exactly ``pedestrians`` on a ring around the robot and ``samples`` world
    samples: one warm-up call (compile) then ``calls`` timed ones on the same state (fresh samples each).

    The intersection env is used because its slot count is 8, so P = 8, 16, 32, 64 are padded to themselves
    (synthetic pads to at least 32). Its model predicts with a Gaussian velocity model instead of constant
    velocity: a random walk of the same shapes, so the cost per replan is the same."""
    env = gym.make(INTERSECTION_ID)
    model = env.unwrapped.model
    agent = agents.make("rssac", env, num_samples=samples)
    obs, info = env.reset(seed=seed)
    agent.reset(seed=seed)
    info = {**info, "pedestrians": ring_measurements(np.asarray(obs[:2], np.float64), pedestrians,
                                                     info["pedestrians"].time, dto=model.dto)}
    _, _, ctx = model.plan_inputs(obs, info)
    start = time.perf_counter()
    agent.act(obs, info)
    compile_time = time.perf_counter() - start
    times = []
    for _ in range(calls):
        start = time.perf_counter()
        agent.act(obs, info)
        times.append(time.perf_counter() - start)
    return {"padded": len(ctx.mask), "compile": compile_time, "median": float(np.median(times)),
            "p95": float(np.percentile(times, 95))}


def crowd_planner_rows(data_dir: Path, steps: int, replans: int) -> list[str]:
    lines = ["", "Crowd navigation, time per replan (exhaustive search: its replanning calls only, every 0.4 s):",
             "", "| env | planner | compile (s) | median (s) | p95 (s) | target (s) |", "|---|---|---|---|---|---|"]
    notes = []
    for scene, name, overrides, target, replans_only, *extra in CROWD_PLANNERS:
        env_extra = extra[0] if extra else {}
        note = missing_scene(data_dir, scene)
        if note:
            notes.append(f"{name}: {note}")
            print(notes[-1], flush=True)
            continue
        r = planner_latency(CROWD_ID, name, overrides, replans if replans_only else steps,
                            env_config={"scene": scene, "data_dir": str(data_dir), **env_extra},
                            replans_only=replans_only)
        label = name + ("".join(f" {k}={v}" for k, v in {**overrides, **env_extra}.items()))
        if target is not None:
            goal = f"≤ {target}"
        elif r["dt"] is not None and r["median"] > r["dt"]:
            goal = f"— (not real time: median > env step {r['dt']} s)"
        else:
            goal = "—"
        lines.append(f"| {CROWD_ID} {scene.upper()} | {label} | {r['compile']:.2f} | {r['median']:.4f} | "
                     f"{r['p95']:.4f} | {goal} |")
        print(lines[-1], flush=True)
    return lines + ([""] + notes if notes else [])


def crowd_scaling_rows(calls: int) -> list[str]:
    lines = ["", f"RSSAC time per replan against the number of pedestrians P and samples M ({calls} timed calls "
             "after one warm-up; CrowdIntersection-v0 model, 8 slots, so P is padded to itself; pedestrians on a "
             "3-m ring around the robot, walking past it):", "",
             "| P | padded P | M | median (s) | p95 (s) | compile (s) |", "|---|---|---|---|---|---|"]
    for m in SCALING_SAMPLES:
        for count in SCALING_PEDESTRIANS:
            r = rssac_scaling(count, m, calls)
            lines.append(f"| {count} | {r['padded']} | {m} | {r['median']:.4f} | {r['p95']:.4f} | {r['compile']:.2f} |")
            print(lines[-1], flush=True)
    return lines


def predictor_latency(name: str, arguments: dict, pedestrians: int, samples: int, calls: int, seed: int = 0) -> dict:
    """Time of one jit-compiled ``predictor.sample(key, histories (pedestrians, 8, 2), samples)`` (a fresh key
    per call, blocked until ready): compile time, median and p95 over ``calls`` after one warm-up call.
    Histories: pedestrians walking past a point on a 3-m ring (``ring_measurements``)."""
    import jax

    from cagefree.predictors import make

    predictor = make(name, **arguments)
    histories = np.asarray(ring_measurements(np.zeros(2), pedestrians, 0.0).history, np.float32)
    run = jax.jit(lambda key, h: predictor.sample(key, h, samples))
    start = time.perf_counter()
    run(jax.random.key(seed), histories).block_until_ready()
    compile_time = time.perf_counter() - start
    times = []
    for i in range(calls):
        start = time.perf_counter()
        run(jax.random.key(seed + 1 + i), histories).block_until_ready()
        times.append(time.perf_counter() - start)
    return {"compile": compile_time, "median": float(np.median(times)), "p95": float(np.percentile(times, 95))}


def crowd_predictor_rows(calls: int) -> list[str]:
    lines = ["", f"Pedestrian predictors, one `sample` call ({calls} timed calls after one warm-up; the learned "
             "one with the weights that held out UNIV):", "",
             "| predictor | pedestrians | samples | compile (s) | median (s) | p95 (s) | target (s) |",
             "|---|---|---|---|---|---|---|"]
    for name, arguments, pedestrians, samples, target in PREDICTOR_TARGETS:
        r = predictor_latency(name, arguments, pedestrians, samples, calls)
        lines.append(f"| {name} | {pedestrians} | {samples} | {r['compile']:.2f} | {r['median']:.4f} | {r['p95']:.4f} "
                     f"| {'—' if target is None else f'≤ {target}'} |")
        print(lines[-1], flush=True)
    return lines


def crowd_env_rows(data_dir: Path, steps: int) -> list[str]:
    lines = ["", "Crowd envs, zero actions, resets inside the timing:", "",
             "| env | steps/s | target |", "|---|---|---|"]
    notes = []
    for env_id, scene, target in CROWD_ENV_TARGETS:
        note = missing_scene(data_dir, scene)
        if note:
            notes.append(f"{env_id}: {note}")
            print(notes[-1], flush=True)
            continue
        config = {"scene": scene, "data_dir": str(data_dir)} if env_id == CROWD_ID else None
        rate = env_throughput(env_id, steps, config=config, zero_actions=True)
        lines.append(f"| {env_id} {scene.upper()} | {rate:,.0f} | {'—' if target is None else f'≥ {target:,}'} |")
        print(lines[-1], flush=True)
    return lines + ([""] + notes if notes else [])


def communication_rows(steps: int, env_steps: int, resets: int = 50) -> list[str]:
    """Motion communication: MCTS-DPW and greedy per action, the first-lap initialisation (a belief-env
    reset: the lap, one DLT + LM fit per class, the MHEKF prior) and env throughput."""
    rows = ["", "Motion communication (`MotionCommunicationBelief-v0`, Table 2.1 settings):", "",
            "| planner | compile (s) | median (s) | p95 (s) | CPU median (s) | target (s) |", "|---|---|---|---|---|---|"]
    for name, overrides, target in COMM_PLANNERS:
        r = planner_latency(COMM_BELIEF_ID, name, overrides, steps)
        rows.append(f"| {name} | {r['compile']:.2f} | {r['median']:.4f} | {r['p95']:.4f} | {r['cpu_median']:.4f} | "
                    f"≤ {target} |")
        print(rows[-1], flush=True)
    env = gym.make(COMM_BELIEF_ID)
    env.reset(seed=0)
    times = []
    for seed in range(1, resets + 1):
        start = time.perf_counter()
        env.reset(seed=seed)
        times.append(time.perf_counter() - start)
    if env_steps <= 0:  # --compile-only
        return rows
    rows += ["", f"First-lap initialisation (belief-env reset, {resets} seeds): median {np.median(times):.4f} s, "
             f"p95 {np.percentile(times, 95):.4f} s.", "", "| env | steps/s (resets included) | target |",
             "|---|---|---|"]
    for env_id, target in COMM_ENV_TARGETS:
        rows.append(f"| {env_id} | {env_throughput(env_id, env_steps):,.0f} | "
                    f"{'—' if target is None else f'≥ {target:,}'} |")
        print(rows[-1], flush=True)
    return rows


def highway_rows(steps: int, env_steps: int) -> list[str]:
    """The highway-env adapter: iLQG, RAT iLQR and PETS per step (configs/highway.yaml) and env throughput
    (highway-env's own simulation dominates it)."""
    rows = ["", "highway-env adapter (`configs/highway.yaml` settings; one step = 1 s):", "",
            "| env | planner | compile (s) | median (s) | p95 (s) |", "|---|---|---|---|---|"]
    for env_id in HIGHWAY_IDS:
        for name in HIGHWAY_PLANNERS:
            r = planner_latency(env_id, name, {}, steps)
            rows.append(f"| {env_id} | {name} | {r['compile']:.2f} | {r['median']:.4f} | {r['p95']:.4f} |")
            print(rows[-1], flush=True)
    if env_steps <= 0:  # --compile-only
        return rows
    rows += ["", "| env | steps/s (zero actions, resets included) |", "|---|---|"]
    for env_id in HIGHWAY_IDS:
        rows.append(f"| {env_id} | {env_throughput(env_id, env_steps, zero_actions=True):,.1f} |")
        print(rows[-1], flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    """The latency tables of ``--sections`` (see the module docstring); returns the exit status."""
    use_single_threaded_xla()  # before JAX creates its backends (unless XLA_FLAGS is set)
    parser = argparse.ArgumentParser(prog="cagefree latency", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200, help="timed act calls per planner")
    parser.add_argument("--out", default=None, help="also write the Markdown table here")
    parser.add_argument("--sections", nargs="+", default=["all"], choices=("all", "crowd") + SECTIONS,
                        metavar="SECTION", help="tables to run: all (default), crowd (the three crowd-* ones) or "
                        f"any of {', '.join(SECTIONS)}")
    parser.add_argument("--env-steps", type=int, default=20_000, help="env steps per throughput row")
    parser.add_argument("--belief-steps", type=int, default=500, help="timed steps per belief-env row and run")
    parser.add_argument("--data-dir", default=DEFAULT_DATA_DIR,
                        help="ETH/UCY folder (Trajectron++ raw/ layout) for the crowd ETH/HOTEL/UNIV rows; a "
                        "relative path is taken from the repo root")
    parser.add_argument("--crowd-steps", type=int, default=100, help="timed act calls per crowd planner")
    parser.add_argument("--crowd-replans", type=int, default=20,
                        help="timed replanning calls of exhaustive search (every 4th env step)")
    parser.add_argument("--comm-steps", type=int, default=100, help="timed act calls per motion-communication planner")
    parser.add_argument("--highway-steps", type=int, default=30, help="timed act calls per highway-env planner")
    parser.add_argument("--highway-env-steps", type=int, default=300, help="env steps per highway-env throughput row")
    parser.add_argument("--scaling-calls", type=int, default=20, help="timed RSSAC calls per (P, M) of the scaling table")
    parser.add_argument("--predictor-calls", type=int, default=500, help="timed sample calls per predictor row")
    parser.add_argument("--compile-only", action="store_true",
                        help="one timed call per planner, env-throughput tables and rows left out")
    args = parser.parse_args(argv)
    if args.compile_only:
        args.steps = args.crowd_steps = args.comm_steps = args.highway_steps = args.crowd_replans = 1
        args.scaling_calls, args.env_steps, args.highway_env_steps, args.predictor_calls = 1, 0, 0, 1
    sections = set()
    for name in args.sections:
        sections |= set(SECTIONS if name == "all" else CROWD_SECTIONS if name == "crowd" else (name,))
    data_dir = resolve_data_dir(args.data_dir)
    import jax

    load = os.getloadavg()[0]
    lines = [f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
             f"jax {jax.__version__}, XLA_FLAGS=`{os.environ.get('XLA_FLAGS', '')}`, "
             f"CAGEFREE_JAX_CACHE=`{os.environ.get('CAGEFREE_JAX_CACHE', '')}`, load average {load:.2f} at the start\n"]
    if "planners" in sections:
        lines += ["| env | planner | compile (s) | median (s) | p95 (s) | CPU median (s) | target (s) |",
                  "|---|---|---|---|---|---|---|"]
    for env_id, planners in (PLANNERS.items() if "planners" in sections else ()):
        for name, overrides, target in planners:
            r = planner_latency(env_id, name, overrides, args.steps)
            label = name + ("".join(f" {k}={v}" for k, v in overrides.items()))
            lines.append(f"| {env_id} | {label} | {r['compile']:.2f} | {r['median']:.4f} | {r['p95']:.4f} | "
                         f"{r['cpu_median']:.4f} | ≤ {target} |")
            print(lines[-1], flush=True)
    if "sacbp" in sections:
        lines += ["", "SACBP time per update against the number of targets (N = 10 samples):", "",
                  "| targets | median (s) | p95 (s) | compile (s) |", "|---|---|---|---|"]
    for k in (SACBP_TARGET_COUNTS if "sacbp" in sections else ()):
        corners = [[0.0, 0.0], [20.0, 20.0]] if k >= 2 else [[0.0, 0.0]]
        r = planner_latency("cagefree/RangeOnlyTrackingBelief-v0", "sacbp", {}, max(20, args.steps // 4),
                            env_config={"num_targets": k, "group_corners": corners})
        lines.append(f"| {k} | {r['median']:.4f} | {r['p95']:.4f} | {r['compile']:.2f} |")
        print(lines[-1], flush=True)
    if args.compile_only:
        sections -= {"envs", "crowd-envs", "throughput", "belief-envs"}
    if "envs" in sections:
        lines += ["", "| env | steps/s | target |", "|---|---|---|"]
    for env_id, target in (ENV_TARGETS.items() if "envs" in sections else ()):
        lines.append(f"| {env_id} | {env_throughput(env_id, args.env_steps):,.0f} | "
                     f"{'—' if target is None else f'≥ {target:,}'} |")
    if "crowd-planners" in sections:
        lines += crowd_planner_rows(data_dir, args.crowd_steps, args.crowd_replans)
    if "crowd-scaling" in sections:
        lines += crowd_scaling_rows(args.scaling_calls)
    if "crowd-envs" in sections:
        lines += crowd_env_rows(data_dir, args.env_steps)
    if "crowd-predictors" in sections:
        lines += crowd_predictor_rows(args.predictor_calls)
    if "communication" in sections:
        lines += communication_rows(args.comm_steps, args.env_steps)
    if "highway" in sections:
        lines += highway_rows(args.highway_steps, args.highway_env_steps)
    if "throughput" in sections:
        lines += throughput_rows(data_dir, args.env_steps)
    if "belief-envs" in sections:
        lines += belief_env_rows(args.belief_steps)
    lines.append(f"\nLoad average {os.getloadavg()[0]:.2f} at the end.")
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
