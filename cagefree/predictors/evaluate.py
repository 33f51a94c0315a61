"""Best-of-M ADE/FDE of the constant-velocity predictor on the ETH/UCY leave-one-out test files.

    cagefree predictors [--data-dir ../shared/data/eth_ucy] [--seed 0] [--noise 0.1]
    python scripts/eval_predictors.py ...      # the same (a thin wrapper)

Protocol (Social GAN / Trajectron++): 8 observed steps (3.2 s) -> 12 predicted (4.8 s), every window of 20
consecutive samples of every pedestrian (stride 1), best of 20 samples; positions in metres, raw file
coordinates. Prints a Markdown table beside Trajectron++'s published best-of-20 numbers (about 10 s on 2 CPU cores).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax

from cagefree.predictors import ConstantVelocityPredictor, ade_fde, load_scene, windows

TRAJECTRON = {"eth": (0.39, 0.83), "hotel": (0.12, 0.21), "univ": (0.20, 0.44), "zara1": (0.15, 0.33),
              "zara2": (0.11, 0.25)}  # Salzmann et al. ECCV 2020, best-of-20 ADE/FDE (m)
SOCIAL_GAN = {"eth": (0.81, 1.52), "hotel": (0.72, 1.61), "univ": (0.60, 1.26)}  # Gupta et al. CVPR 2018, best-of-20
DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "eth_ucy"  # beside the repo (as before)


def main(argv: list[str] | None = None) -> int:
    """Print the ADE/FDE table (see the module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog="cagefree predictors", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--noise", type=float, default=ConstantVelocityPredictor().noise)
    ap.add_argument("--samples", type=int, default=20)
    args = ap.parse_args(argv)
    cv = ConstantVelocityPredictor(noise=args.noise)
    rows, sums, t0 = [], [0.0] * 4, time.perf_counter()
    for i, scene in enumerate(TRAJECTRON):
        hist, fut = windows(load_scene(args.data_dir, scene, "test"))
        best = ade_fde(cv.sample(jax.random.fold_in(jax.random.key(args.seed), i), hist, args.samples), fut)
        mean = ade_fde(cv.mean(hist)[:, None], fut)
        vals = [float(v) for v in (*best, *mean)]
        sums = [s + v for s, v in zip(sums, vals)]
        ta, tf = TRAJECTRON[scene]
        sgan = "{:.2f} / {:.2f}".format(*SOCIAL_GAN[scene]) if scene in SOCIAL_GAN else ""
        rows.append(f"| {scene.upper()} | {len(hist)} | {vals[0]:.2f} / {vals[1]:.2f} | {vals[2]:.2f} / {vals[3]:.2f} "
                    f"| {ta:.2f} / {tf:.2f} | {sgan} |")
    n = len(TRAJECTRON)
    print(f"| scene | windows | CV best-of-{args.samples} ADE / FDE (m) | CV mean (M = 1) ADE / FDE (m) "
          "| Trajectron++ best-of-20 ADE / FDE (m) | Social GAN best-of-20 |\n|---|---|---|---|---|---|")
    print("\n".join(rows))
    print(f"| average | | {sums[0] / n:.2f} / {sums[1] / n:.2f} | {sums[2] / n:.2f} / {sums[3] / n:.2f} | 0.19 / 0.41 | |")
    print(f"\nCV noise = {cv.noise} m/s per step, fit_steps = {cv.fit_steps}, seed = {args.seed}, "
          f"{time.perf_counter() - t0:.1f} s on {jax.devices()[0].platform}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
