"""ADE/FDE and NLL of the pedestrian predictors on the ETH/UCY leave-one-out test files, beside the published rows.

    cagefree predictors [--data-dir ../shared/data/eth_ucy] [--seed 0] [--noise 0.1] [--predictors a,b]
    cagefree predictors train --held-out SCENE ...   # train the learned predictor (cagefree/predictors/train.py)
    python scripts/eval_predictors.py ...      # the same (a thin wrapper)

Protocol (Social GAN / Trajectron++): 8 observed steps (3.2 s) -> 12 predicted (4.8 s), every window of 20
consecutive samples of every pedestrian of the held-out scene's test files (stride 1), positions in metres, raw
file coordinates. For each predictor and scene: best of 20 samples ADE / FDE (the published metric), the mean
over the same 20 samples (what a planner that uses every sample sees), and the negative log-likelihood of the
true future (nats per window, the exact density of its 12 × 2 coordinates in m; "learned" uses the weights
that held the scene out). Prints Markdown tables (about 20 s on 2 CPU cores).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cagefree.predictors import ConstantVelocityPredictor, SCENES, load_scene, make, windows

# best-of-20 ADE / FDE (m), ETH, HOTEL, UNIV, ZARA1, ZARA2 (shared/spec/crowd_navigation.md, 2026-12-17)
PUBLISHED = {
    "Trajectron++ as published (ECCV 2020; its preprocessing used future frames)":
        ((0.39, 0.83), (0.12, 0.21), (0.20, 0.44), (0.15, 0.33), (0.11, 0.25)),
    "Trajectron++ with that leak fixed (its repository, issue 53)":
        ((0.67, 1.18), (0.18, 0.28), (0.30, 0.54), (0.25, 0.41), (0.18, 0.32)),
    "Social GAN (2018)": ((0.87, 1.62), (0.67, 1.37), (0.76, 1.52), (0.35, 0.68), (0.42, 0.84)),
    "Social-STGCNN (2020)": ((0.64, 1.11), (0.49, 0.85), (0.44, 0.79), (0.34, 0.53), (0.30, 0.48)),
    "AgentFormer (2021)": ((0.45, 0.75), (0.14, 0.22), (0.25, 0.45), (0.18, 0.30), (0.14, 0.24)),
    "MID (2022)": ((0.39, 0.66), (0.13, 0.22), (0.22, 0.45), (0.17, 0.30), (0.13, 0.27)),
    "SocialVAE (2022)": ((0.41, 0.58), (0.13, 0.19), (0.21, 0.36), (0.17, 0.29), (0.13, 0.22)),
    "LED (2023)": ((0.39, 0.58), (0.11, 0.17), (0.26, 0.43), (0.18, 0.26), (0.13, 0.22)),
    "EigenTrajectory (2023)": ((0.36, 0.53), (0.12, 0.19), (0.24, 0.43), (0.19, 0.33), (0.14, 0.24)),
    "MoFlow (2025)": ((0.40, 0.57), (0.11, 0.17), (0.23, 0.39), (0.15, 0.26), (0.12, 0.22)),
}
PUBLISHED_AVERAGE = {"Trajectron++ as published (ECCV 2020; its preprocessing used future frames)": (0.19, 0.41),
                     "Trajectron++ with that leak fixed (its repository, issue 53)": (0.32, 0.55)}
LABELS = {"constant_velocity": "constant velocity (ours, noise {noise})", "learned": "learned MDN (ours, leave-one-out)"}
DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "eth_ucy"  # beside the repo (as before)


def scores(predictor, key, histories, futures, num_samples: int = 20) -> dict[str, float]:
    """Best-of-M and mean-over-M ADE/FDE (m) of M samples, and the mean NLL (nats per window) where the
    predictor has ``log_prob``; computed in chunks of windows (bounded memory)."""
    total = {k: 0.0 for k in ("ade", "fde", "mean_ade", "mean_fde", "nll")}
    n = len(histories)
    for i, start in enumerate(range(0, n, 4096)):
        h, f = jnp.asarray(histories[start:start + 4096]), jnp.asarray(futures[start:start + 4096], jnp.float32)
        d = jnp.linalg.norm(predictor.sample(jax.random.fold_in(key, i), h, num_samples) - f[:, None], axis=-1)
        total["ade"] += float(d.mean(-1).min(-1).sum())
        total["fde"] += float(d[..., -1].min(-1).sum())
        total["mean_ade"] += float(d.mean(-1).mean(-1).sum())
        total["mean_fde"] += float(d[..., -1].mean(-1).sum())
        total["nll"] += -float(predictor.log_prob(h, f).sum()) if hasattr(predictor, "log_prob") else float("nan")
    return {k: v / n for k, v in total.items()}


def evaluate(data_dir, names=("constant_velocity", "learned"), seed: int = 0, num_samples: int = 20,
             noise: float = ConstantVelocityPredictor().noise, weights_dir=None) -> dict[str, dict[str, dict]]:
    """{predictor name: {scene: scores}} on the five test scenes (``scores``)."""
    out: dict[str, dict[str, dict]] = {name: {} for name in names}
    for i, scene in enumerate(SCENES):
        hist, fut = windows(load_scene(data_dir, scene, "test"))
        for name in names:
            predictor = (make("learned", held_out=scene, weights_dir=weights_dir) if name == "learned"
                         else make(name, noise=noise))
            out[name][scene] = {**scores(predictor, jax.random.fold_in(jax.random.key(seed), i), hist, fut,
                                         num_samples), "windows": len(hist)}
    return out


def tables(results: dict[str, dict[str, dict]], num_samples: int = 20, noise: float = 0.1) -> str:
    """The Markdown tables of ``evaluate``'s results beside the published rows."""
    head = "| method | " + " | ".join(s.upper() for s in SCENES) + " | average |\n" + "|---" * (len(SCENES) + 2) + "|"
    lines = [f"Best of {num_samples} ADE / FDE (m):", "", head]
    for name, per in results.items():
        ade = [per[s]["ade"] for s in SCENES]
        fde = [per[s]["fde"] for s in SCENES]
        cells = [f"{a:.2f} / {f:.2f}" for a, f in zip(ade, fde)] + [f"**{np.mean(ade):.2f} / {np.mean(fde):.2f}**"]
        lines.append(f"| {LABELS.get(name, name).format(noise=noise)} | " + " | ".join(cells) + " |")
    for label, rows in PUBLISHED.items():
        avg = PUBLISHED_AVERAGE.get(label, tuple(round(float(np.mean([r[j] for r in rows])), 2) for j in (0, 1)))
        lines.append(f"| {label} | " + " | ".join(f"{a:.2f} / {f:.2f}" for a, f in rows)
                     + f" | {avg[0]:.2f} / {avg[1]:.2f} |")
    lines += ["", f"Mean over the same {num_samples} samples ADE / FDE (m), and NLL of the true future "
              "(nats per window, lower is better):", "", head]
    for name, per in results.items():
        ade = [per[s]["mean_ade"] for s in SCENES]
        fde = [per[s]["mean_fde"] for s in SCENES]
        nll = [per[s]["nll"] for s in SCENES]
        label = LABELS.get(name, name).format(noise=noise)
        lines.append(f"| {label}, mean | " + " | ".join(f"{a:.2f} / {f:.2f}" for a, f in zip(ade, fde))
                     + f" | {np.mean(ade):.2f} / {np.mean(fde):.2f} |")
        lines.append(f"| {label}, NLL | " + " | ".join(f"{v:.1f}" for v in nll) + f" | {np.mean(nll):.1f} |")
    windows_ = next(iter(results.values()))
    lines += ["", "Windows per scene: " + ", ".join(f"{s.upper()} {windows_[s]['windows']}" for s in SCENES) + "."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the tables (see the module docstring), or ``train ...``: the training command; returns the exit
    status."""
    argv = list(argv if argv is not None else __import__("sys").argv[1:])
    if argv[:1] == ["train"]:
        from cagefree.predictors.train import main as train_main

        return train_main(argv[1:])
    from cagefree.jax_setup import use_single_threaded_xla

    ap = argparse.ArgumentParser(prog="cagefree predictors", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=ConstantVelocityPredictor().noise, help="constant velocity's noise")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--predictors", default="constant_velocity,learned", help="comma-separated: constant_velocity, learned")
    ap.add_argument("--weights-dir", type=Path, default=None, help="the learned predictor's weights (default: shipped)")
    args = ap.parse_args(argv)
    names = tuple(n for n in args.predictors.split(",") if n)
    bad = [n for n in names if n not in ("constant_velocity", "learned")]
    if bad or not names:
        ap.error(f"--predictors: unknown {bad}: expected a comma-separated subset of constant_velocity, learned")
    use_single_threaded_xla()
    t0 = time.perf_counter()
    results = evaluate(args.data_dir, names, args.seed, args.samples, args.noise, args.weights_dir)
    print(tables(results, args.samples, args.noise))
    print(f"\nseed = {args.seed}, {time.perf_counter() - t0:.1f} s on {jax.devices()[0].platform}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
