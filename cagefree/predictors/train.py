"""Train the learned predictor on one ETH/UCY leave-one-out split and write its weights.

    cagefree predictors train --held-out univ [--data-dir ../shared/data/eth_ucy] [--seed 0] [--out DIR]
    cagefree predictors train --held-out all          # the five shipped splits, one after the other
    python scripts/train_predictor.py ...             # the same (a thin wrapper)

Split ``S`` trains on ``raw/S/train/*.txt`` and keeps the params with the lowest NLL on ``raw/S/val/*.txt``
(the other sequences' temporal train/val parts, the Social GAN / Trajectron++ split); the files of ``raw/S/test``
(the held-out scene) are never read, and training refuses to start if any training or validation file belongs to
one of the held-out sequences. The weights go to ``<out>/<S>.npz`` with ``<S>.json`` beside it: the network
layout, the npz's sha256 and the record of what it was trained on (every file's name and sha256, the held-out
files, the settings and the seed, the loss history and the time taken). Defaults reproduce the shipped
weights in ``cagefree/predictors/weights/`` (bit for bit on the same machine and JAX version; XLA builds may
round differently elsewhere). About 1-3 minutes per split on 2 shared CPU cores.
"""
from __future__ import annotations

import argparse
import hashlib
import platform
import re
import sys
import time
from pathlib import Path

from cagefree.predictors.data import SCENES, load_file, scene_dir, windows
from cagefree.predictors.learned import FitSettings, Layout, LearnedPredictor, fit

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "eth_ucy"  # beside the repo
# the full sequences each scene holds out (its test files), by the data README; checked against the files too
HELD_OUT_SEQUENCES = {"eth": ("biwi_eth",), "hotel": ("biwi_hotel",), "univ": ("students001", "students003"),
                      "zara1": ("crowds_zara01",), "zara2": ("crowds_zara02",)}


def sequence(name: str) -> str:
    """A file's sequence: its stem without the ``_train`` / ``_val`` suffix (``crowds_zara01_train.txt`` ->
    ``crowds_zara01``)."""
    return re.sub(r"_(train|val)$", "", Path(name).stem)


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def split_files(data_dir: str | Path, held_out: str) -> dict[str, list[Path]]:
    """The ``train``, ``val`` and ``test`` files of a leave-one-out split (sorted by name).

    Raises FileNotFoundError for a missing folder or an empty one, ValueError for an unknown scene or when a
    training or validation file belongs to a held-out sequence (the scene's test files or
    ``HELD_OUT_SEQUENCES``)."""
    if held_out not in SCENES:
        raise ValueError(f"held_out={held_out!r} is invalid: expected one of {list(SCENES)}")
    files = {}
    for split in ("train", "val", "test"):
        folder = scene_dir(data_dir, held_out, split)
        files[split] = sorted(folder.glob("*.txt"))
        if not files[split]:
            raise FileNotFoundError(f"{folder} holds no *.txt files")
    check_hygiene(held_out, [f.name for f in files["train"] + files["val"]], [f.name for f in files["test"]],
                  [sha256(f) for f in files["train"] + files["val"]], [sha256(f) for f in files["test"]])
    return files


def check_hygiene(held_out: str, used: list[str], test: list[str], used_sha: list[str] = (),
                  test_sha: list[str] = ()) -> None:
    """ValueError unless no file in ``used`` (training and validation file names) is of a held-out sequence
    (those of the ``test`` file names and ``HELD_OUT_SEQUENCES[held_out]``) and no used file has the bytes
    (sha256) of a test file."""
    banned = {sequence(n) for n in test} | set(HELD_OUT_SEQUENCES[held_out])
    leaks = sorted(n for n in used if sequence(n) in banned)
    same = sorted(set(used_sha) & set(test_sha))
    if leaks or same:
        raise ValueError(f"split {held_out!r} would train on its held-out scene: files {leaks} are of the "
                         f"held-out sequences {sorted(banned)}" + (f"; sha256 {same} equal a test file's" if same else ""))


def _windows(files: list[Path]):
    import numpy as np

    parts = [windows(load_file(f)) for f in files]
    return (np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])), [len(p[0]) for p in parts]


def train_split(held_out: str, data_dir: str | Path = DEFAULT_DATA, out_dir: str | Path = WEIGHTS_DIR,
                layout: Layout = Layout(), settings: FitSettings = FitSettings(), progress: bool = True,
                command: str = "") -> tuple[LearnedPredictor, Path]:
    """Train split ``held_out`` (module docstring) and write ``<out_dir>/<held_out>.{npz,json}``; returns the
    predictor and the json path."""
    import jax

    files = split_files(data_dir, held_out)
    train, train_counts = _windows(files["train"])
    val, val_counts = _windows(files["val"])
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=settings.steps, desc=f"train {held_out}", unit="step", file=sys.stderr, dynamic_ncols=True)

    def report(step: int, record: dict) -> None:
        if bar is not None:
            bar.update(step - bar.n)
            bar.set_postfix(val_nll=f"{record['val_nll']:.2f}", best=f"{record['best_val_nll']:.2f}")

    t0 = time.perf_counter()
    predictor, history = fit(train, val, layout, settings, report)
    if bar is not None:
        bar.close()
    info = {
        "held_out": held_out,
        "held_out_files": [{"name": f.name, "sha256": sha256(f)} for f in files["test"]],
        "train_files": [{"name": f.name, "sha256": sha256(f), "windows": n} for f, n in zip(files["train"], train_counts)],
        "val_files": [{"name": f.name, "sha256": sha256(f), "windows": n} for f, n in zip(files["val"], val_counts)],
        "settings": {k: v for k, v in vars(settings).items()},
        "history": {k: (round(v, 4) if isinstance(v, float) else v) for k, v in history.items()
                    if k not in ("train_nll", "val_nll", "steps")},
        "curve": {"steps": history["steps"], "train_nll": [round(v, 3) for v in history["train_nll"]],
                  "val_nll": [round(v, 3) for v in history["val_nll"]]},
        "seconds": round(time.perf_counter() - t0, 1),
        "machine": f"{platform.machine()}, jax {jax.__version__}",
        "command": command or f"cagefree predictors train --held-out {held_out} --seed {settings.seed}",
    }
    path = predictor.save(Path(out_dir) / held_out, info)
    return LearnedPredictor.load(path), path


def main(argv: list[str] | None = None) -> int:
    """Train the ``--held-out`` split(s) (module docstring); returns the exit status."""
    from cagefree.jax_setup import use_single_threaded_xla

    ap = argparse.ArgumentParser(prog="cagefree predictors train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--held-out", required=True, choices=(*SCENES, "all"), help="the scene to leave out, or all")
    ap.add_argument("--data-dir", type=Path, default=DEFAULT_DATA, help="the ETH/UCY folder (Trajectron++ raw/ layout)")
    ap.add_argument("--out", type=Path, default=WEIGHTS_DIR, help="folder for <scene>.npz/.json (default: the "
                    "package's shipped weights)")
    ap.add_argument("--seed", type=int, default=FitSettings.seed)
    ap.add_argument("--steps", type=int, default=FitSettings.steps)
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    use_single_threaded_xla()  # as everywhere in the package: faster for this small network on 2 shared cores
    settings = FitSettings(steps=args.steps, seed=args.seed)
    for scene in SCENES if args.held_out == "all" else (args.held_out,):
        command = f"cagefree predictors train --held-out {scene} --seed {args.seed}" + \
                  (f" --steps {args.steps}" if args.steps != FitSettings.steps else "")
        predictor, path = train_split(scene, args.data_dir, args.out, Layout(), settings, not args.no_progress, command)
        h = predictor.info["history"]
        print(f"{scene}: best val NLL {h['best_val_nll']:.2f} nats at step {h['best_step']} "
              f"(from {h['initial_val_nll']:.2f}), {predictor.info['seconds']:.0f} s -> {path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
