"""Predictors: the ETH/UCY loader and windows, the constant-velocity predictor, best-of-M ADE/FDE."""
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree.predictors import ConstantVelocityPredictor, Track, ade_fde, load_file, load_scene, windows
from test_core import SCENARIO_WORDS

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"
GENERIC = ["constant_velocity.py", "metrics.py", "__init__.py", "learned.py"]


def _write(tmp_path, text, name="f.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


def _line(n=20, v=(0.5, -0.25), start=(1.0, 2.0)):
    return np.asarray(start) + np.arange(n)[:, None] * np.asarray(v)


# -- loader -------------------------------------------------------------------------------------------
def test_loader_frames_ids_and_gaps(tmp_path):
    rows = ["780\t1.0\t0.0\t0.0", "780\t2.0\t5.0\t5.0", "790\t1.0\t1.0\t0.5", "800\t1.0\t2.0\t1.0",
            "800\t2.0\t5.5\t5.0",  # ped 2 is absent at 790: two tracks
            "830\t3.0\t9.0\t9.0", "840\t3.0\t9.0\t9.5"]  # no one at 810, 820
    tracks = load_file(_write(tmp_path, "\n".join(rows) + "\n"))
    got = [(t.ped_id, t.start, len(t)) for t in tracks]
    assert got == [(1.0, 0, 3), (2.0, 0, 1), (2.0, 2, 1), (3.0, 5, 2)]
    np.testing.assert_array_equal(tracks[0].positions, [[0, 0], [1, 0.5], [2, 1]])
    assert tracks[-1].source == "f.txt"
    ucy = load_file(_write(tmp_path, "10.0\t4.0\t1.5\t2.5\n20.0\t4.0\t1.75\t2.5\n", "g.txt"))
    assert [(t.ped_id, t.start, len(t)) for t in ucy] == [(4.0, 0, 2)]


@pytest.mark.parametrize("text,match", [
    ("780\t1.0\t0.0\n", r"expected 4 tab-separated columns frame_id, ped_id, x, y"),
    ("780\t1.0\tx\t0.0\n", r"f.txt:1: columns .* must be numbers"),
    ("\n", r"no rows"),
    ("780\t1.0\tnan\t0.0\n", r"non-finite"),
    ("780\t1.0\t0\t0\n780\t1.0\t1\t1\n", r"ped_id 1 appears twice"),
])
def test_malformed_files_say_what_is_expected(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        load_file(_write(tmp_path, text))


def test_missing_files_and_folders_name_what_is_expected(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no ETH/UCY file .*nope.txt"):
        load_file(tmp_path / "nope.txt")
    with pytest.raises(FileNotFoundError, match=r"raw/eth/test"):
        load_scene(tmp_path, "eth", "test")
    (tmp_path / "raw" / "eth" / "test").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match=r"no \*.txt files"):
        load_scene(tmp_path, "eth", "test")
    with pytest.raises(ValueError, match=r"scene='mars'.*one of"):
        load_scene(tmp_path, "mars", "test")
    with pytest.raises(ValueError, match=r"split='dev'"):
        load_scene(tmp_path, "eth", "dev")


def test_real_eth_test_file_matches_a_direct_parse():
    if not (DATA / "raw" / "eth" / "test" / "biwi_eth.txt").is_file():
        pytest.skip(f"ETH/UCY data not found at {DATA} (expected raw/eth/test/biwi_eth.txt)")
    raw = np.loadtxt(DATA / "raw" / "eth" / "test" / "biwi_eth.txt", delimiter="\t")
    tracks = load_scene(DATA, "eth", "test")
    assert len({t.ped_id for t in tracks}) == len(np.unique(raw[:, 1])) == 360
    assert sum(len(t) for t in tracks) == len(raw) == 5492
    assert len(tracks) == 360  # no gaps within a track
    assert min(t.start for t in tracks) == 0  # frame 780 -> t = 0
    first = raw[raw[:, 1] == tracks[0].ped_id]
    np.testing.assert_array_equal(tracks[0].positions, first[:, 2:])
    assert tracks[0].start == first[0, 0] // 10 - 78
    assert load_scene(DATA / "raw", "eth", "test")[5].ped_id == tracks[5].ped_id  # the raw folder also works


def test_windows_count_and_content():
    tracks = [Track(1.0, 0, _line(25)), Track(2.0, 3, _line(19)), Track(3.0, 0, _line(20, start=(9, 9)))]
    hist, fut = windows(tracks)
    assert hist.shape == (6 + 0 + 1, 8, 2) and fut.shape == (7, 12, 2)
    np.testing.assert_array_equal(hist[2], _line(25)[2:10])
    np.testing.assert_array_equal(fut[2], _line(25)[10:22])
    np.testing.assert_array_equal(fut[-1], _line(20, start=(9, 9))[8:])
    assert windows(tracks, obs=2, pred=3)[0].shape == (21 + 15 + 16, 2, 2)
    assert windows(tracks[1:2])[0].shape == (0, 8, 2)


# -- constant-velocity predictor ----------------------------------------------------------------------
def test_zero_noise_on_a_straight_track_is_exact():
    hist, fut = windows([Track(1.0, 0, _line(30)), Track(2.0, 0, _line(20, v=(-0.125, 1.0)))])
    cv = ConstantVelocityPredictor(noise=0.0)
    samples = cv.sample(jax.random.key(0), hist, 3)
    assert samples.shape == (hist.shape[0], 3, 12, 2)
    ade, fde = ade_fde(samples, fut)
    assert float(ade) == 0.0 and float(fde) == 0.0
    assert float(ade_fde(cv.mean(hist)[:, None], fut)[0]) == 0.0
    lsq = ConstantVelocityPredictor(noise=0.0, fit_steps=5).mean(hist)
    np.testing.assert_allclose(lsq, fut, atol=1e-5)


def test_least_squares_velocity_averages_the_noise():
    rng = np.random.default_rng(0)
    hist = _line(8)[None] + rng.normal(0, 0.05, (500, 8, 2))
    v2 = ConstantVelocityPredictor(fit_steps=2).mean(hist)[:, 0] - hist[:, -1]
    v8 = ConstantVelocityPredictor(fit_steps=8).mean(hist)[:, 0] - hist[:, -1]
    assert float(jnp.std(v8 - 0.4 * jnp.array([0.5, -0.25]) / 0.4)) < 0.5 * float(jnp.std(v2))


def test_samples_shapes_seeding_and_jit():
    cv = ConstantVelocityPredictor()
    hist = jnp.asarray(_line(8))[None].repeat(4, 0)
    a = cv.sample(jax.random.key(1), hist, 20)
    assert a.shape == (4, 20, 12, 2) and cv.mean(hist).shape == (4, 12, 2)
    np.testing.assert_array_equal(a, cv.sample(jax.random.key(1), hist, 20))
    assert not np.allclose(a, cv.sample(jax.random.key(2), hist, 20))
    jitted = jax.jit(lambda k, h: cv.sample(k, h, 5))
    np.testing.assert_array_equal(jitted(jax.random.key(1), hist), cv.sample(jax.random.key(1), hist, 5))
    assert ConstantVelocityPredictor(horizon=3).sample(jax.random.key(0), hist, 2).shape == (4, 2, 3, 2)


def test_empirical_spread_matches_the_configured_noise():
    cv = ConstantVelocityPredictor(noise=0.2, dt=0.4)
    hist = jnp.asarray(_line(8))[None]
    s = np.asarray(cv.sample(jax.random.key(3), hist, 20000))[0]                  # (M, 12, 2)
    dev = s - np.asarray(cv.mean(hist))[0]
    k = np.arange(1, 13)
    expected = 0.4 * 0.2 * np.sqrt(k * (k + 1) * (2 * k + 1) / 6)
    np.testing.assert_allclose(dev.std(0), np.stack([expected] * 2, 1), rtol=0.03)
    np.testing.assert_allclose(dev.mean(0), 0, atol=4 * expected.max() / np.sqrt(20000))
    # the velocity increments are the random walk's steps: std = noise per step, per axis
    path = np.concatenate([np.broadcast_to(hist[0, -2:], (20000, 2, 2)), s], 1)
    increments = np.diff(path, 2, axis=1) / 0.4
    np.testing.assert_allclose(increments.std((0, 1)), 0.2, rtol=0.02)


def test_bad_predictor_inputs_say_what_is_wrong():
    cv = ConstantVelocityPredictor()
    with pytest.raises(ValueError, match=r"histories must have shape \(P, H, 2\)"):
        cv.sample(jax.random.key(0), jnp.zeros((8, 2)), 2)
    with pytest.raises(ValueError, match=r"H=1 .*fit_steps=2"):
        cv.mean(jnp.zeros((3, 1, 2)))
    with pytest.raises(ValueError, match=r"num_samples=0"):
        cv.sample(jax.random.key(0), jnp.zeros((3, 8, 2)), 0)
    for bad in ({"noise": -0.1}, {"dt": 0}, {"horizon": 0}, {"fit_steps": 1}, {"noise": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            ConstantVelocityPredictor(**bad)


# -- metrics ------------------------------------------------------------------------------------------
def test_ade_fde_by_hand():
    futures = np.zeros((2, 2, 2))
    samples = np.zeros((2, 2, 2, 2))
    samples[0, 0] = [[3, 4], [0, 0]]      # displacements 5, 0: ADE 2.5, FDE 0
    samples[0, 1] = [[1, 0], [0, 2]]      # 1, 2: ADE 1.5, FDE 2   -> min ADE 1.5, min FDE 0
    samples[1, 0] = [[0, 1], [0, 1]]      # 1, 1: ADE 1, FDE 1
    samples[1, 1] = [[0, 3], [0, 3]]      # 3, 3                   -> 1, 1
    ade, fde = ade_fde(samples, futures)
    assert float(ade) == pytest.approx((1.5 + 1) / 2) and float(fde) == pytest.approx((0 + 1) / 2)


def test_ade_fde_bad_shapes():
    with pytest.raises(ValueError, match=r"samples must have shape \(N, M, T, 2\)"):
        ade_fde(np.zeros((2, 12, 2)), np.zeros((2, 12, 2)))
    with pytest.raises(ValueError, match=r"futures must have shape"):
        ade_fde(np.zeros((2, 3, 12, 2)), np.zeros((2, 8, 2)))
    with pytest.raises(ValueError, match=r"N, M, T >= 1"):
        ade_fde(np.zeros((0, 3, 12, 2)), np.zeros((0, 12, 2)))


def test_generic_predictor_modules_never_name_a_scenario():
    root = Path(__file__).resolve().parents[1] / "cagefree" / "predictors"
    hits = [f"{name}:{n}: {line}" for name in GENERIC
            for n, line in enumerate((root / name).read_text().splitlines(), 1) if SCENARIO_WORDS.search(line)]
    assert not hits, hits
