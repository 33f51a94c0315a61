"""The synthetic social-force crowd: determinism, NaN structure, density, speeds, repulsion, validation."""
import dataclasses

import numpy as np
import pytest

from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd

SEEDS = range(20)
STEPS, DT, HISTORY = 25, 0.4, 7


def _crowds(params: SyntheticCrowdParams) -> list[np.ndarray]:
    return [synthetic_crowd(np.random.default_rng(s), params, STEPS, DT, HISTORY) for s in SEEDS]


@pytest.fixture(scope="module")
def crowds() -> list[np.ndarray]:
    return _crowds(SyntheticCrowdParams())


def _close_fraction(tracks: np.ndarray, threshold: float = 0.4) -> float:
    """Fraction of (sample, pair of present pedestrians) closer than ``threshold`` m."""
    i, j = np.triu_indices(tracks.shape[1], 1)
    dist = np.linalg.norm(tracks[:, i] - tracks[:, j], axis=-1)
    both = np.isfinite(dist)
    return float((dist[both] < threshold).sum() / max(both.sum(), 1))


def test_determinism():
    p = SyntheticCrowdParams()
    a = synthetic_crowd(np.random.default_rng(3), p, STEPS)
    b = synthetic_crowd(np.random.default_rng(3), p, STEPS)
    c = synthetic_crowd(np.random.default_rng(4), p, STEPS)
    assert np.array_equal(a, b, equal_nan=True)
    assert not np.array_equal(a, c, equal_nan=True)


def test_shape_and_nan_structure(crowds):
    p = SyntheticCrowdParams()
    for tracks in crowds:
        assert tracks.shape == (HISTORY + STEPS + 1, p.num_pedestrians, 2)
        present = np.isfinite(tracks[..., 0])
        assert np.array_equal(present, np.isfinite(tracks[..., 1]))          # x and y NaN together
        assert np.all(np.abs(tracks[present]) <= p.half_width)
        starts = np.diff(present.astype(int), axis=0, prepend=0) == 1
        assert np.all(starts.sum(axis=0) <= 1)                               # one contiguous run each
    assert synthetic_crowd(np.random.default_rng(0), p, 0, history=0).shape == (1, p.num_pedestrians, 2)
    assert synthetic_crowd(np.random.default_rng(0), p, 4, dt=0.25, history=2).shape == (7, p.num_pedestrians, 2)
    empty = dataclasses.replace(p, num_pedestrians=0)
    assert synthetic_crowd(np.random.default_rng(0), empty, STEPS).shape == (HISTORY + STEPS + 1, 0, 2)


def test_density(crowds):
    counts = np.concatenate([np.isfinite(t[..., 0]).sum(axis=1) for t in crowds])
    assert 8 <= counts.mean() <= 16, counts.mean()
    # steady state from the first sample: the history part is about as dense as the episode part
    first = np.mean([np.isfinite(t[:HISTORY, :, 0]).sum(axis=1).mean() for t in crowds])
    assert 0.7 * counts.mean() <= first <= 1.3 * counts.mean(), (first, counts.mean())


def test_speeds(crowds):
    speeds = np.concatenate([np.linalg.norm(np.diff(t, axis=0), axis=-1).ravel() / DT for t in crowds])
    median = np.median(speeds[np.isfinite(speeds)])
    assert 0.9 <= median <= 1.5, median


def test_social_force_keeps_pedestrians_apart(crowds):
    with_force = np.mean([_close_fraction(t) for t in crowds])
    without = np.mean([_close_fraction(t) for t in _crowds(SyntheticCrowdParams(repulsion=0.0))])
    assert with_force < 0.02
    assert with_force < 0.4 * without, (with_force, without)


def test_validation():
    with pytest.raises(ValueError, match="-1.5"):
        SyntheticCrowdParams(half_width=-1.5)
    with pytest.raises(ValueError, match="num_pedestrians"):
        SyntheticCrowdParams(num_pedestrians=2.5)
    with pytest.raises(ValueError, match="goal_tolerance"):
        SyntheticCrowdParams(goal_tolerance=2.0, margin=1.0)
    with pytest.raises(ValueError, match="speed_clip"):
        SyntheticCrowdParams(speed_clip=(2.0, 0.5))
    with pytest.raises(ValueError, match="steps=-1"):
        synthetic_crowd(np.random.default_rng(0), SyntheticCrowdParams(), -1)
    with pytest.raises(ValueError, match="dt=0"):
        synthetic_crowd(np.random.default_rng(0), SyntheticCrowdParams(), 5, dt=0.0)
