"""Trajectory predictors: maps from measured position histories to samples of future positions.

Generic part (no scenario): ``ConstantVelocityPredictor`` (linear-Gaussian, pure JAX, batched), ``GaussianVelocityPredictor``
(a known velocity distribution), ``LearnedPredictor`` (a mixture density network over constant-velocity
residuals, ``learned``) and the best-of-M ``ade_fde`` metric. Data part: ``data`` reads the ETH/UCY text files
(Trajectron++ layout) and cuts them into fixed-length evaluation ``windows``; ``train`` fits the learned
predictor on a leave-one-out split; ``make`` builds a predictor by name, loading the shipped weights.

Every predictor has ``sample(key, histories, num_samples)``: histories (P, H, 2) measured positions, oldest
first, the last one now (m) -> (P, num_samples, horizon, 2) sampled future positions at ``dt``, 2·dt, … (the
``protocols.TrajectoryPredictor`` contract), deterministic given the JAX key.
"""
from __future__ import annotations

import functools
from pathlib import Path

from cagefree.predictors.constant_velocity import ConstantVelocityPredictor
from cagefree.predictors.gaussian_velocity import GaussianVelocityPredictor
from cagefree.predictors.data import SCENES, Track, load_file, load_scene, windows
from cagefree.predictors.learned import LearnedPredictor
from cagefree.predictors.metrics import ade_fde

NAMES = ("constant_velocity", "gaussian_velocity", "learned")
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"  # <held_out>.npz + <held_out>.json per split


@functools.lru_cache(maxsize=None)
def _load_learned(path: str) -> LearnedPredictor:
    return LearnedPredictor.load(path)


def make(name: str, held_out: str | None = None, weights_dir: str | Path | None = None, **settings):
    """A predictor by name.

    ``"constant_velocity"`` and ``"gaussian_velocity"``: ``ConstantVelocityPredictor(**settings)`` /
    ``GaussianVelocityPredictor(**settings)`` (today's defaults without settings). ``"learned"``: the shipped
    weights of the leave-one-out split that held out ``held_out`` (one of ``SCENES``: it never saw that
    scene's files), from ``weights_dir`` (default: the package's ``weights/``; sha256-checked, loaded once
    per process). Raises ValueError for an unknown name, a missing or unknown ``held_out`` or settings the
    predictor does not take, FileNotFoundError when the weights are missing.
    """
    if name not in NAMES:
        raise ValueError(f"predictor {name!r} is unknown: expected one of {list(NAMES)}")
    if name == "learned":
        if held_out not in SCENES:
            raise ValueError(f"make('learned') needs held_out= one of {list(SCENES)} (the scene its weights never "
                             f"saw), got {held_out!r}")
        if settings:
            raise ValueError(f"make('learned') takes no settings, got {sorted(settings)}")
        folder = Path(weights_dir) if weights_dir is not None else WEIGHTS_DIR
        path = folder / f"{held_out}.json"
        if not path.is_file():
            raise FileNotFoundError(f"no learned-predictor weights {path}: train them with "
                                    f"`cagefree predictors train --held-out {held_out} --out {folder}`")
        return _load_learned(str(path.resolve()))
    if held_out is not None or weights_dir is not None:
        raise ValueError(f"make({name!r}) takes no held_out or weights_dir (those are for 'learned')")
    cls = ConstantVelocityPredictor if name == "constant_velocity" else GaussianVelocityPredictor
    unknown = sorted(set(settings) - set(cls.__dataclass_fields__))
    if unknown:
        raise ValueError(f"make({name!r}) got unknown settings {unknown}: {cls.__name__} takes "
                         f"{sorted(cls.__dataclass_fields__)}")
    return cls(**settings)


__all__ = ["ConstantVelocityPredictor", "GaussianVelocityPredictor", "LearnedPredictor", "NAMES", "SCENES",
           "WEIGHTS_DIR", "ade_fde", "make", "Track", "load_file", "load_scene", "windows"]
