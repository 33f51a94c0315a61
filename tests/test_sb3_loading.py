"""Loading SB3 models: no unpickling (a pickled payload is refused or replaced, never run), sha256 checks against
the sidecar, validated ``sb3`` settings and sidecar contents."""
import base64
import json
import pathlib
import shutil
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import yaml

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from cagefree import agents  # noqa: E402
from cagefree.agents.sb3 import ALGORITHMS, SB3Agent  # noqa: E402
from cagefree.training import train, verify_model  # noqa: E402

PC = "cagefree/PedestrianCrossing-v0"
CONFIG = {"max_steps": 8}
ALGO_KWARGS = {"ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 1},
               "sac": {"learning_starts": 0, "batch_size": 8, "buffer_size": 64},
               "td3": {"learning_starts": 0, "batch_size": 8, "buffer_size": 64},
               "ddpg": {"learning_starts": 0, "batch_size": 8, "buffer_size": 64}}


@pytest.fixture(autouse=True)
def one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A PPO model trained by ``cagefree.training.train`` (with its sidecar) for 32 steps."""
    out = tmp_path_factory.mktemp("ppo")
    hp = out / "ppo.yml"
    hp.write_text(yaml.safe_dump({PC: {"n_timesteps": 32, "policy": "MlpPolicy", "n_steps": 16, "batch_size": 16,
                                       "n_epochs": 1, "policy_kwargs": "dict(net_arch=[8])"}}))
    return train(PC, "ppo", out=out, env_config=CONFIG, hyperparams_path=hp, progress=False)


def actions(policy, env, n=4):
    obs, _ = env.reset(seed=0)
    out = []
    for _ in range(n):
        action = policy(obs)
        out.append(action)
        obs, *_ = env.step(action)
    return np.array(out)


def rewrite_data(src, dst, edit):
    """Copy the zip ``src`` to ``dst`` with its ``data`` JSON replaced by ``edit(data)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            content = zin.read(item.filename)
            if item.filename == "data":
                content = json.dumps(edit(json.loads(content))).encode()
            zout.writestr(item, content)


class Payload:
    """Unpickling this writes ``marker``: what a malicious model could do instead."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return pathlib.Path.write_text, (pathlib.Path(self.marker), "ran")


def pickled(obj):
    import cloudpickle

    return {":type:": "<class 'x'>", ":serialized:": base64.b64encode(cloudpickle.dumps(obj)).decode()}


def test_agent_acts_as_the_trained_model(trained):
    model, path = trained
    env = gym.make(PC, config=CONFIG)
    agent = agents.make("sb3", env, path=str(path))
    space = env.action_space
    expected = actions(lambda o: np.clip(model.predict(o, deterministic=True)[0], space.low, space.high), env)
    np.testing.assert_array_equal(actions(agent.act, env), expected)
    assert agent.policy.num_timesteps == 32 and agent.policy.policy_kwargs == {"net_arch": [8]}


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_loadable_algorithm_loads_without_sidecar(algo, tmp_path):
    env = gym.make(PC, config=CONFIG)
    model = getattr(sb3, algo.upper())("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, device="cpu", seed=0,
                                       **ALGO_KWARGS[algo])
    model.learn(16)
    model.save(tmp_path / "model.zip")
    agent = SB3Agent.load(tmp_path / "model.zip", algo=algo, env=env)
    expected = actions(lambda o: model.predict(o, deterministic=True)[0], env)
    np.testing.assert_allclose(actions(agent.act, env), expected, rtol=0, atol=0)
    with pytest.raises(ValueError, match="pass env="):
        SB3Agent.load(tmp_path / "model.zip", algo=algo)  # no sidecar spaces, no env


def test_a_pickled_payload_is_never_run(trained, tmp_path):
    _, path = trained
    env = gym.make(PC, config=CONFIG)
    marker = tmp_path / "marker"
    for key in ("evil", "policy_kwargs"):  # a new entry, an entry SB3 would unpickle
        bad = tmp_path / f"{key}.zip"
        rewrite_data(path, bad, lambda d: {**d, key: pickled(Payload(marker))})
        with pytest.raises(ValueError, match=rf"\['{key}'\].*pickled"):
            agents.make("sb3", env, path=str(bad), algo="ppo")
        assert not marker.exists()
    # the entries SB3 itself pickles are replaced, not unpickled: the model loads and the payload never runs
    replaced = tmp_path / "replaced.zip"
    rewrite_data(path, replaced, lambda d: {**d, "observation_space": pickled(Payload(marker)),
                                            "clip_range": pickled(Payload(marker))})
    agent = agents.make("sb3", env, path=str(replaced), algo="ppo")
    assert not marker.exists() and agent.observation_space.shape == env.observation_space.shape


def test_model_is_checked_against_its_sha256(trained, tmp_path):
    _, path = trained
    meta = json.loads(path.with_suffix(".json").read_text())
    assert verify_model(path) == path and verify_model(path, meta["sha256"]) == path
    env = gym.make(PC, config=CONFIG)
    with pytest.raises(ValueError, match=r"sha256 [0-9a-f]{64}, but sha256= expects " + "0" * 64):
        agents.make("sb3", env, path=str(path), sha256="0" * 64)  # e.g. a shipped model's recorded hash
    tampered = tmp_path / path.name
    rewrite_data(path, tampered, lambda d: {**d, "verbose": 1})
    shutil.copy(path.with_suffix(".json"), tampered.with_suffix(".json"))
    with pytest.raises(ValueError, match=f"sha256 [0-9a-f]{{64}}, but its sidecar .* records {meta['sha256']}"):
        agents.make("sb3", env, path=str(tampered))
    with pytest.raises(ValueError, match="sha256"):
        verify_model(tampered)


def test_missing_or_garbage_model_files_are_clear_errors(trained, tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match="cagefree train"):
        verify_model(tmp_path / "missing.zip")
    (tmp_path / "garbage.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a zip"):
        verify_model(tmp_path / "garbage.zip")
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as z:
        z.writestr("policy.pth", b"")
    with pytest.raises(ValueError, match="without a 'data' entry"):
        verify_model(tmp_path / "empty.zip")
    (tmp_path / "bad_sidecar.zip").write_bytes((tmp_path / "empty.zip").read_bytes())
    (tmp_path / "bad_sidecar.json").write_text("[1]")
    with pytest.raises(ValueError, match="JSON object"):
        verify_model(tmp_path / "bad_sidecar.zip")
    import cagefree.training.files

    size = trained[1].stat().st_size
    monkeypatch.setattr(cagefree.training.files, "MAX_MODEL_BYTES", size - 1)
    with pytest.raises(ValueError, match=f"has {size} bytes; an SB3 model may have at most {size - 1}"):
        verify_model(trained[1])
    with zipfile.ZipFile(tmp_path / "bomb.zip", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("data", "{}")
        z.writestr("policy.pth", bytes(10 * size))
    assert (tmp_path / "bomb.zip").stat().st_size < size
    with pytest.raises(ValueError, match=f"unpacks to {10 * size + 2} bytes"):
        verify_model(tmp_path / "bomb.zip")


def test_sb3_settings_are_validated(trained):
    _, path = trained
    env = gym.make(PC, config=CONFIG)
    settings = agents.resolve_settings("sb3", env, {"path": str(path)})
    assert settings == {"path": str(path), "algo": None, "deterministic": True, "sha256": None}
    for bad, match in (({"algo": "dqn"}, "algo"), ({"bogus": 1}, "bogus"), ({"deterministic": "maybe"}, "determ"),
                       ({"path": 3}, "path"), ({"sha256": "abc"}, "sha256")):
        with pytest.raises(ValueError, match=match):
            agents.resolve_settings("sb3", env, {"path": str(path), **bad})
    with pytest.raises(ValueError, match="path=<model.zip>"):
        agents.make("sb3", env)
    with pytest.raises(ValueError, match="'ppo' model"):
        agents.make("sb3", env, path=str(path), algo="sac")  # the sidecar says ppo


def test_sidecar_contents_are_validated(trained, tmp_path):
    model, path = trained
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["observation_space"]["type"] == "Box" and len(meta["action_space"]["low"]) == 2
    env = gym.make(PC, config=CONFIG)
    shape = env.observation_space.shape
    norm = {"mean": [0.0] * shape[0], "var": [1.0] * shape[0], "clip": 10.0, "epsilon": 1e-8}
    bads = [{"observation_normalization": {**norm, "var": [float("inf")] * shape[0]}},
            {"observation_normalization": {k: v for k, v in norm.items() if k != "clip"}},
            {"observation_normalization": {**norm, "clip": -1.0}},
            {"action_space": {"type": "Box", "low": [1.0], "high": [0.0], "dtype": "float32"}},
            {"action_space": {"type": "Dict"}}]
    for i, bad in enumerate(bads):
        copy = tmp_path / f"m{i}.zip"
        shutil.copy(path, copy)
        copy.with_suffix(".json").write_text(json.dumps({**meta, **bad}))
        with pytest.raises(ValueError, match="observation_normalization|action_space"):
            SB3Agent.load(copy, env=env)
    copy.with_suffix(".json").write_text(json.dumps({**meta, "observation_normalization": norm}))
    assert SB3Agent.load(copy, env=env).observation_normalization is not None


def test_an_algo_other_than_the_sidecars_fails_when_settings_resolve(tmp_path):
    """``--set sb3.algo=td3`` on a PPO model fails while the benchmark resolves settings, before any episode."""
    model = tmp_path / "m_ppo.zip"
    model.write_bytes(b"not read here")
    model.with_suffix(".json").write_text(json.dumps({"algo": "ppo"}))
    env = gym.make("cagefree/PedestrianCrossing-v0", config={"max_steps": 8})
    with pytest.raises(ValueError, match="algo='td3' is invalid.*'ppo' model"):
        agents.resolve_settings("sb3", env, {"path": str(model), "algo": "td3"})
    assert agents.resolve_settings("sb3", env, {"path": str(model), "algo": "ppo"})["algo"] == "ppo"
