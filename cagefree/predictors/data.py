"""ETH/UCY pedestrian trajectories in the Trajectron++ raw layout, and fixed-length evaluation windows.

Layout: ``<data_dir>/raw/<scene>/<split>/*.txt`` (``data_dir`` may also be the ``raw`` folder itself), scene
∈ {eth, hotel, univ, zara1, zara2}, split ∈ {train, val, test}. Each file: tab-separated rows
``frame_id  ped_id  x  y`` (x, y in metres), no header, frame step 10 = 0.4 s. As in Trajectron++'s
``process_data.py``, the time index is ``t = frame_id // 10 − min(frame_id // 10)`` per file; positions are
kept raw (no mean subtraction). See ``shared/data/eth_ucy/README.md`` for provenance and quirks.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
SPLITS = ("train", "val", "test")
COLUMNS = ("frame_id", "ped_id", "x", "y")
FRAME_STEP = 10
DT = 0.4  # s per time index


@dataclass(frozen=True)
class Track:
    """One pedestrian's consecutive samples: ``positions`` (T, 2) in metres at time indices
    ``start, start + 1, …, start + T − 1`` (0.4 s apart) of ``source`` (a file name)."""

    ped_id: float
    start: int
    positions: np.ndarray
    source: str = ""

    def __len__(self) -> int:
        return len(self.positions)


def _parse(path: Path) -> np.ndarray:
    """Rows of a raw file as an (R, 4) float array; ValueError naming the file and line if malformed."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise ValueError(f"{path} is not a text file ({err.reason} at byte {err.start}): expected UTF-8 text rows "
                         f"of tab-separated {', '.join(COLUMNS)}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if len(parts) != 4:
            raise ValueError(f"{path}:{n}: expected 4 tab-separated columns {', '.join(COLUMNS)}, "
                             f"got {len(parts)}: {line!r}")
        try:
            rows.append([float(p) for p in parts])
        except ValueError:
            raise ValueError(f"{path}:{n}: columns {', '.join(COLUMNS)} must be numbers, got {line!r}") from None
    if not rows:
        raise ValueError(f"{path} has no rows; expected tab-separated columns {', '.join(COLUMNS)}")
    data = np.asarray(rows)
    bad = ~np.isfinite(data).all(1)
    if bad.any():
        raise ValueError(f"{path}: non-finite value in row {int(np.argmax(bad)) + 1} of {', '.join(COLUMNS)}")
    return data


def load_file(path: str | Path) -> list[Track]:
    """One raw file -> its tracks, sorted by (start, ped_id). A pedestrian's samples are split into separate
    tracks where time indices are missing (none are in the shipped files).

    Raises:
        FileNotFoundError: no such file.
        ValueError: malformed rows, or one pedestrian twice at one time index.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no ETH/UCY file {path} (expected tab-separated {', '.join(COLUMNS)})")
    data = _parse(path)
    t = np.floor_divide(data[:, 0], FRAME_STEP).astype(np.int64)
    t -= t.min()
    tracks = []
    for pid in np.unique(data[:, 1]):
        sel = data[:, 1] == pid
        ti, order = t[sel], np.argsort(t[sel], kind="stable")
        ti, xy = ti[order], data[sel][order, 2:4]
        if (np.diff(ti) == 0).any():
            raise ValueError(f"{path}: ped_id {pid:g} appears twice at time index {ti[np.argmax(np.diff(ti) == 0)]}")
        cuts = np.flatnonzero(np.diff(ti) > 1) + 1
        for seg_t, seg_xy in zip(np.split(ti, cuts), np.split(xy, cuts)):
            tracks.append(Track(float(pid), int(seg_t[0]), seg_xy.copy(), path.name))
    return sorted(tracks, key=lambda tr: (tr.start, tr.ped_id))


def scene_dir(data_dir: str | Path, scene: str, split: str) -> Path:
    """The folder of ``scene``/``split`` under ``data_dir`` (the ``eth_ucy`` folder or its ``raw`` folder)."""
    if scene not in SCENES:
        raise ValueError(f"scene={scene!r} is invalid: expected one of {list(SCENES)}")
    if split not in SPLITS:
        raise ValueError(f"split={split!r} is invalid: expected one of {list(SPLITS)}")
    root = Path(data_dir)
    for base in (root / "raw", root):
        if (base / scene / split).is_dir():
            return base / scene / split
    raise FileNotFoundError(f"no ETH/UCY folder for scene {scene!r}, split {split!r}: expected "
                            f"{root / 'raw' / scene / split} (or {root / scene / split}) holding *.txt files")


def load_scene(data_dir: str | Path, scene: str, split: str = "test") -> list[Track]:
    """All tracks of the ``*.txt`` files of ``scene``/``split`` (files in name order; time indices per file).

    Raises:
        FileNotFoundError: the folder is missing or holds no ``*.txt`` file.
        ValueError: a bad scene/split name or a malformed file.
    """
    folder = scene_dir(data_dir, scene, split)
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise FileNotFoundError(f"{folder} holds no *.txt files (expected tab-separated {', '.join(COLUMNS)})")
    return [tr for f in files for tr in load_file(f)]


def windows(tracks: Sequence[Track], obs: int = 8, pred: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Every window of ``obs + pred`` consecutive samples of every track, stride 1 (the Social GAN /
    Trajectron++ evaluation protocol): histories (N, obs, 2) and futures (N, pred, 2), in metres.

    A track of length T gives max(0, T − obs − pred + 1) windows, in track order then time order.
    """
    if obs < 1 or pred < 1:
        raise ValueError(f"windows needs obs >= 1 and pred >= 1, got obs={obs}, pred={pred}")
    length = obs + pred
    chunks = [np.lib.stride_tricks.sliding_window_view(tr.positions, length, axis=0).transpose(0, 2, 1)
              for tr in tracks if len(tr) >= length]
    if not chunks:
        return np.zeros((0, obs, 2)), np.zeros((0, pred, 2))
    w = np.concatenate(chunks)                                          # (N, obs + pred, 2)
    return np.ascontiguousarray(w[:, :obs]), np.ascontiguousarray(w[:, obs:])
