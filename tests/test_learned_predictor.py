"""The learned predictor: shapes, seeding, its density against the explicit Gaussian, leave-one-out hygiene of the
shipped weights, a small training run, loading, and the crowd env's ``predictor`` key."""
import json
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cagefree import agents
from cagefree.predictors import SCENES, WEIGHTS_DIR, ConstantVelocityPredictor, LearnedPredictor, make, windows, Track
from cagefree.predictors import learned as lp
from cagefree.predictors import train as tp

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"
CROWD = "cagefree/CrowdNavigation-v0"


def _histories(p=5, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(0, 0.5, (p, 1, 2))
    return (rng.normal(0, 3, (p, 1, 2)) + v * np.arange(8)[None, :, None]
            + rng.normal(0, 0.02, (p, 8, 2))).astype(np.float32)


def _tiny(key=0, components=2):
    layout = lp.Layout(hidden=(8,), components=components)
    params = lp.init_params(jax.random.key(key), layout)
    params = {k: v + 0.3 * jax.random.normal(jax.random.key(key + 1 + i), v.shape) for i, (k, v) in enumerate(params.items())}
    return LearnedPredictor(params, layout)


@pytest.mark.parametrize("name", ["constant_velocity", "learned"])
def test_make_gives_samples_of_the_documented_shape_and_dtype(name):
    predictor = make(name, **({"held_out": "univ"} if name == "learned" else {}))
    hist = _histories(5)
    s = predictor.sample(jax.random.key(0), hist, 7)
    assert s.shape == (5, 7, 12, 2) and s.dtype == jnp.float32
    assert np.isfinite(np.asarray(s)).all()
    assert (predictor.dt, predictor.horizon) == (0.4, 12)
    np.testing.assert_array_equal(s, predictor.sample(jax.random.key(0), hist, 7))       # same key, same samples
    assert not np.allclose(s, predictor.sample(jax.random.key(1), hist, 7))
    assert predictor.log_prob(hist, s[:, 0]).shape == (5,) and predictor.mean(hist).shape == (5, 12, 2)
    assert make("constant_velocity") == ConstantVelocityPredictor()                        # today's behaviour


def test_make_rejects_bad_names_and_arguments():
    with pytest.raises(ValueError, match=r"predictor 'trajectron' is unknown.*constant_velocity"):
        make("trajectron")
    with pytest.raises(ValueError, match=r"held_out= one of"):
        make("learned")
    with pytest.raises(ValueError, match=r"held_out= one of"):
        make("learned", held_out="mars")
    with pytest.raises(ValueError, match=r"unknown settings \['nosie'\]"):
        make("constant_velocity", nosie=0.2)
    with pytest.raises(FileNotFoundError, match=r"cagefree predictors train --held-out eth"):
        make("learned", held_out="eth", weights_dir="/nonexistent")


def test_mixture_density_is_the_explicit_gaussian_and_samples_follow_it():
    """One component: e = G diag(σ) ε per axis, so log_prob is the Gaussian with covariance G diag(σ²) Gᵀ; the
    samples' covariance matches it."""
    predictor = _tiny(components=1)
    hist = _histories(1, seed=3)
    log_w, mean, sigma, rho = lp.heads(predictor.params, lp.to_local(jnp.asarray(hist), *lp.agent_frame(jnp.asarray(hist))[:2]), predictor.layout)
    g = lp.ar_matrix(rho, 12)[0, 0]                                    # (2, 12, 12)
    cov = [g[a] @ np.diag(np.asarray(sigma[0, 0, :, a]) ** 2) @ g[a].T for a in range(2)]
    samples = np.asarray(predictor.sample(jax.random.key(0), hist, 10000))[0]     # (M, 12, 2) world
    origin, heading, s = (np.asarray(x)[0] for x in lp.agent_frame(jnp.asarray(hist)))
    local = np.asarray(lp.to_local(jnp.asarray(samples), jnp.asarray(origin), jnp.asarray(heading)))
    resid = local - np.asarray(lp.cv_local(jnp.asarray(s), 12, jnp.float32)) - np.asarray(mean[0, 0])
    for a in range(2):
        np.testing.assert_allclose(np.cov(resid[..., a].T), cov[a], rtol=0.1, atol=0.02 * np.max(cov[a]))
    x = samples[:3]
    got = np.asarray(predictor.log_prob(np.repeat(hist, 3, 0), x))
    want = sum(-0.5 * np.einsum("mi,ij,mj->m", resid[:3, :, a], np.linalg.inv(cov[a]), resid[:3, :, a])
               - 0.5 * np.linalg.slogdet(2 * np.pi * cov[a])[1] for a in range(2))
    np.testing.assert_allclose(got, want, rtol=1e-3)


def test_constant_velocity_density_is_its_gaussian():
    cv = ConstantVelocityPredictor(noise=0.2)
    hist = _histories(2)
    fut = np.asarray(cv.sample(jax.random.key(4), hist, 1))[:, 0]
    g = np.tril(np.ones((12, 12))) @ np.tril(np.ones((12, 12)))       # double cumsum of i.i.d. steps
    cov = (0.4 * 0.2) ** 2 * g @ g.T
    e = fut - np.asarray(cv.mean(hist))
    want = sum(-0.5 * np.einsum("pi,ij,pj->p", e[..., a], np.linalg.inv(cov), e[..., a])
               - 0.5 * np.linalg.slogdet(2 * np.pi * cov)[1] for a in range(2))
    np.testing.assert_allclose(cv.log_prob(hist, fut), want, rtol=1e-4)


def test_the_agent_frame_makes_the_predictor_rotation_equivariant():
    predictor = _tiny()
    hist = _histories(4)
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s], [s, c]], np.float32)
    a = np.asarray(predictor.sample(jax.random.key(2), hist, 5))
    b = np.asarray(predictor.sample(jax.random.key(2), hist @ rot.T + 3.0, 5))
    np.testing.assert_allclose(a @ rot.T + 3.0, b, atol=2e-4)


@pytest.mark.parametrize("scene", SCENES)
def test_shipped_split_never_trained_on_its_held_out_scene(scene):
    meta = json.loads((WEIGHTS_DIR / f"{scene}.json").read_text())
    assert meta["held_out"] == scene
    used = meta["train_files"] + meta["val_files"]
    test = meta["held_out_files"]
    assert used and test
    tp.check_hygiene(scene, [f["name"] for f in used], [f["name"] for f in test], [f["sha256"] for f in used],
                     [f["sha256"] for f in test])
    held = set(tp.HELD_OUT_SEQUENCES[scene])
    assert {tp.sequence(f["name"]) for f in test} == held
    assert not {tp.sequence(f["name"]) for f in used} & held
    other = set().union(*(tp.HELD_OUT_SEQUENCES[s] for s in SCENES if s != scene))
    assert other <= {tp.sequence(f["name"]) for f in meta["train_files"]}   # it did see every other scene
    folder = DATA / "raw" / scene / "test"
    if folder.is_dir():  # the recorded held-out files are the data's test files, byte for byte
        assert sorted((f.name, tp.sha256(f)) for f in folder.glob("*.txt")) == sorted((f["name"], f["sha256"]) for f in test)


def test_hygiene_check_refuses_a_leaking_split(tmp_path):
    with pytest.raises(ValueError, match=r"would train on its held-out scene.*students003_train.txt"):
        tp.check_hygiene("univ", ["biwi_eth_train.txt", "students003_train.txt"], ["students001.txt", "students003.txt"])
    with pytest.raises(ValueError, match=r"sha256"):
        tp.check_hygiene("eth", ["copy.txt"], ["biwi_eth.txt"], ["abc"], ["abc"])
    for split, names in {"train": ["biwi_hotel_train.txt", "biwi_eth_train.txt"], "val": ["biwi_hotel_val.txt"],
                         "test": ["biwi_eth.txt"]}.items():
        (tmp_path / "raw" / "eth" / split).mkdir(parents=True)
        for n in names:
            (tmp_path / "raw" / "eth" / split / n).write_text("0\t1\t0\t0\n")
    with pytest.raises(ValueError, match=r"biwi_eth_train.txt"):
        tp.split_files(tmp_path, "eth")


def test_loading_checks_the_sha256_and_the_layout(tmp_path):
    predictor = make("learned", held_out="hotel")
    path = predictor.save(tmp_path / "p")
    again = LearnedPredictor.load(path)
    assert again == predictor and hash(again) == hash(predictor)
    meta = json.loads(path.read_text())
    assert meta["sha256"] == tp.sha256(tmp_path / "p.npz") and meta["held_out"] == "hotel"
    data = bytearray((tmp_path / "p.npz").read_bytes())
    data[-100] ^= 1
    (tmp_path / "p.npz").write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"sha256 .* does not match"):
        LearnedPredictor.load(path)
    for name in SCENES:  # the shipped files are intact and small
        npz = WEIGHTS_DIR / f"{name}.npz"
        assert npz.stat().st_size < 300_000
        assert json.loads((WEIGHTS_DIR / f"{name}.json").read_text())["sha256"] == tp.sha256(npz)
    with pytest.raises(ValueError, match=r"H=5 .*H >= 8"):
        predictor.sample(jax.random.key(0), np.zeros((2, 5, 2)), 3)
    with pytest.raises(ValueError, match=r"trained on H = 8"):
        predictor.sample(jax.random.key(0), np.zeros((2, 9, 2)), 3)


def _synthetic_windows(n, seed):
    """Walkers that turn left or right at random: a bimodal future that constant velocity cannot fit."""
    rng = np.random.default_rng(seed)
    tracks = []
    for i in range(n):
        heading, speed, turn = rng.uniform(0, 2 * np.pi), rng.uniform(0.3, 0.6), rng.choice([-0.15, 0.15])
        angles = heading + np.concatenate([np.zeros(8), turn * np.arange(1, 13)])
        steps = speed * np.stack([np.cos(angles), np.sin(angles)], 1) + rng.normal(0, 0.02, (20, 2))
        tracks.append(Track(float(i), 0, np.cumsum(steps, 0)))
    return windows(tracks)


def test_a_small_training_run_lowers_the_validation_loss():
    layout = lp.Layout(hidden=(16,), components=2)
    settings = lp.FitSettings(steps=150, batch_size=64, eval_every=50, warmup_steps=10)
    train, val = _synthetic_windows(300, 0), _synthetic_windows(100, 1)
    predictor, history = lp.fit(train, val, layout, settings)
    assert history["best_val_nll"] < history["initial_val_nll"] - 20
    assert history["val_nll"][-1] < history["val_nll"][0] and history["steps"] == [50, 100, 150]
    again, _ = lp.fit(train, val, layout, settings)
    assert again == predictor                                               # reproducible from the seed


def test_crowd_env_plans_with_the_learned_predictor():
    env = gym.make(CROWD, config={"predictor": "learned", "max_steps": 3})
    model = env.unwrapped.model
    assert isinstance(model.predictor, LearnedPredictor) and model.predictor.info["held_out"] == "eth"
    agent = agents.make("rssac", env, horizon_s=1.2, num_samples=4)
    obs, info = env.reset(seed=0)
    agent.reset(seed=0)
    obs, reward, *_ = env.step(agent.act(obs, info))
    assert np.isfinite(reward) and agent.last_info["predictions"].shape[0] == 4
    default = gym.make(CROWD).unwrapped.model.predictor
    assert isinstance(default, ConstantVelocityPredictor)


def test_bad_predictor_values_raise():
    with pytest.raises(ValueError, match=r"predictor='trajectron' is invalid: expected one of \['constant_velocity', 'learned'\]"):
        gym.make(CROWD, config={"predictor": "trajectron"})
    with pytest.raises(ValueError, match=r"predictor='learned' is invalid for scene 'intersection'"):
        gym.make("cagefree/CrowdIntersection-v0", config={"predictor": "learned"})
