"""SB3 training: RL Zoo conf files, the model's sidecar metadata and its use by the benchmark, torch threads,
scripts/train_sb3.py's argument errors."""
import csv
import hashlib
import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cagefree.config import CONFIG_DIR
from cagefree.training import ALGORITHMS, hyperparameters, parse_kwargs

# keys RL Zoo's ExperimentManager consumes itself; every other key is passed to the algorithm
ZOO_KEYS = {"n_timesteps", "policy", "n_envs", "policy_kwargs", "env_kwargs", "normalize", "frame_stack",
            "env_wrapper", "vec_env_wrapper", "callback", "monitor_kwargs", "noise_type", "noise_std"}


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_sb3_yml_is_an_rl_zoo_conf_file(algo):
    sb3 = pytest.importorskip("stable_baselines3")
    table = yaml.safe_load((CONFIG_DIR / "sb3" / f"{algo}.yml").read_text())
    accepted = set(inspect.signature(getattr(sb3, algo.upper())).parameters)
    for env_id, hp in table.items():
        assert isinstance(hp["n_timesteps"], float | int) and hp["n_timesteps"] > 0, env_id
        assert isinstance(hp["policy"], str), env_id
        assert isinstance(hp["policy_kwargs"], str) and isinstance(eval(hp["policy_kwargs"]), dict)  # as RL Zoo does
        assert parse_kwargs(hp["policy_kwargs"]) == eval(hp["policy_kwargs"])
        assert set(hp) - ZOO_KEYS <= accepted, set(hp) - ZOO_KEYS - accepted
        assert all(not isinstance(v, str) for k, v in hp.items() if k not in ZOO_KEYS)  # "3e-4" would be a string
        assert hyperparameters(env_id, algo) == hp


def test_parse_kwargs_accepts_literals_only():
    assert parse_kwargs("dict(net_arch=[64, 64], log_std_init=-1.0)") == {"net_arch": [64, 64], "log_std_init": -1.0}
    assert parse_kwargs({"net_arch": [8]}) == {"net_arch": [8]}
    for text in ("dict(activation_fn=nn.ReLU)", "__import__('os').getcwd()", "dict(**x)", "[1]"):
        with pytest.raises(ValueError):
            parse_kwargs(text)


def test_train_writes_sidecar_that_the_benchmark_reads(tmp_path):
    pytest.importorskip("stable_baselines3")
    from cagefree.benchmark import main
    from cagefree.training import train

    env_id = "cagefree/RangeOnlyTracking-v0"
    hp = tmp_path / "ppo.yml"
    hp.write_text(yaml.safe_dump({env_id: {"n_timesteps": 16, "policy": "MlpPolicy", "n_envs": 1, "n_steps": 16,
                                           "batch_size": 16, "n_epochs": 1, "policy_kwargs": "dict(net_arch=[8])"}}))
    _, path = train(env_id, "ppo", seed=3, out=tmp_path, env_config={"num_targets": 2}, hyperparams_path=hp,
                    progress=False)
    meta = json.loads(path.with_suffix(".json").read_text())
    spaces = {key: meta.pop(key) for key in ("observation_space", "action_space")}
    assert meta.pop("trainer") == "sb3" and 0 < meta.pop("train_seconds") < 600
    assert meta == {"env_id": env_id, "env_config": {"num_targets": 2}, "algo": "ppo", "policy": "MlpPolicy",
                    "timesteps": 16, "seed": 3, "sha256": hashlib.sha256(path.read_bytes()).hexdigest()}
    assert spaces["action_space"]["type"] == "Box" and spaces["observation_space"]["dtype"] == "float32"

    config = tmp_path / "cfg.yaml"
    config.write_text(yaml.safe_dump({"env_id": env_id, "env": {"num_targets": 2}, "summary_columns": [],
                                      "experiments": {"a": {"runs": [{"label": "Random", "agent": "random"}]}}}))
    assert main(["--config", str(config), "--episodes", "1", "--max-steps", "3", "--out", str(tmp_path / "out"),
                 "--sb3", f"PPO={path}"]) == 0
    with open(tmp_path / "out" / "episodes.csv") as f:
        rows = {r["label"]: r for r in csv.DictReader(f)}
    assert rows["PPO"]["length"] == "3" and json.loads(rows["PPO"]["settings"])["algo"] == "ppo"


def test_observation_normalization_is_saved_and_applied_as_vecnormalize(tmp_path):
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from cagefree.agents import SB3Agent
    from cagefree.training import train

    env_id = "cagefree/RangeOnlyTracking-v0"
    hp = tmp_path / "ppo.yml"
    hp.write_text(yaml.safe_dump({env_id: {"n_timesteps": 32, "policy": "MlpPolicy", "n_envs": 1, "n_steps": 32,
                                           "batch_size": 16, "n_epochs": 1, "policy_kwargs": "dict(net_arch=[8])",
                                           "normalize": "{'norm_obs': True, 'norm_reward': False}"}}))
    model, path = train(env_id, "ppo", out=tmp_path, env_config={"num_targets": 2}, hyperparams_path=hp,
                        progress=False)
    norm = json.loads(path.with_suffix(".json").read_text())["observation_normalization"]
    env = gym.make(env_id, config={"num_targets": 2})
    agent = SB3Agent.load(path, env=env)
    reference = VecNormalize(DummyVecEnv([lambda: gym.make(env_id, config={"num_targets": 2})]), norm_reward=False)
    reference.obs_rms.mean, reference.obs_rms.var = np.array(norm["mean"]), np.array(norm["var"])
    assert np.any(np.array(norm["var"]) != 1.0)  # statistics were gathered
    obs, _ = env.reset(seed=1)
    expected, _ = model.predict(reference.normalize_obs(obs[None])[0], deterministic=True)
    expected = np.clip(expected, env.action_space.low, env.action_space.high)
    np.testing.assert_allclose(agent.act(obs), expected, atol=1e-5)
    with pytest.raises(ValueError, match="observation_normalization"):
        SB3Agent(model, observation_normalization={**norm, "mean": [0.0]})


def test_train_sets_torch_threads_while_training(tmp_path, monkeypatch):
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from cagefree.training import train

    seen = []
    learn = sb3.PPO.learn
    monkeypatch.setattr(sb3.PPO, "learn", lambda self, *a, **k: (seen.append(torch.get_num_threads()),
                                                                 learn(self, *a, **k))[1])
    env_id = "cagefree/PedestrianCrossing-v0"
    hp = tmp_path / "ppo.yml"
    hp.write_text(yaml.safe_dump({env_id: {"n_timesteps": 16, "policy": "MlpPolicy", "n_steps": 16, "batch_size": 16,
                                           "n_epochs": 1, "policy_kwargs": "dict(net_arch=[8])"}}))
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        train(env_id, "ppo", out=tmp_path, env_config={"max_steps": 8}, hyperparams_path=hp, progress=False)
        assert seen == [1] and torch.get_num_threads() == 2  # 1 while training (the default), restored after
        for bad in (0, -1, 1.5, True, 10**6):
            with pytest.raises(ValueError, match="threads"):
                train(env_id, "ppo", out=tmp_path, hyperparams_path=hp, threads=bad)
        assert seen == [1]
    finally:
        torch.set_num_threads(previous)


def test_train_sb3_rejects_ids_without_recipe_and_bad_arguments(tmp_path, capsys):
    import importlib.util

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("train_sb3", root / "scripts" / "train_sb3.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    for args, message in ((["--env", "cagefree/RangeOnlyTracking-v0"], "the ids with one are ['cagefree/"),
                          (["--algo", "td3"], "invalid choice"), (["--threads", "0"], "--threads"),
                          (["--timesteps", "0"], "--timesteps"), (["--env-config", "{bad"], "--env-config"),
                          (["--hyperparams", str(tmp_path / "none.yml")], "none.yml")):
        with pytest.raises(SystemExit) as exc:
            script.main([*args, "--out", str(tmp_path / "out")])
        assert exc.value.code == 2 and message in capsys.readouterr().err, args
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, str(root / "scripts" / "train_sb3.py"), "--env",
                           "cagefree/RangeOnlyTracking-v0", "--out", str(tmp_path / "out")], capture_output=True,
                          text=True, env=env, timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "no ppo recipe for 'cagefree/RangeOnlyTracking-v0'" in proc.stderr
    assert not (tmp_path / "out").exists()


def test_every_baseline_id_has_recipes():
    """PPO on every learned-baseline id, SAC as well on every one with a Box action space (SB3 recipes; the
    JAX ones cover the ids with a functional env)."""
    import gymnasium as gym

    from cagefree import functional

    ids = ["PedestrianCrossing-v0", "RangeOnlyTrackingBelief-v0", "ObjectManipulationBelief-v0", "CrowdNavigation-v0",
           "CrowdIntersection-v0", "MotionCommunicationBelief-v0", "HighwayFast-v0"]
    jax_recipes = {a: yaml.safe_load((CONFIG_DIR / "jax" / f"{a}.yml").read_text()) for a in ALGORITHMS}
    for name in ids:
        env_id = f"cagefree/{name}"
        box = isinstance(gym.spec(env_id).entry_point and gym.make(env_id).action_space, gym.spaces.Box)
        for algo in ("ppo", "sac") if box else ("ppo",):
            hyperparameters(env_id, algo)
            if env_id in functional.ids():
                assert env_id in jax_recipes[algo], (env_id, algo)


def test_an_sb3_sac_actor_exports_to_a_policy_file_that_acts_the_same(tmp_path):
    """What ``cagefree train --ship`` ships for an SB3 SAC model: the actor alone (no torch needed), whose
    tanh-squashed mean is SB3's deterministic action."""
    pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    import numpy as np

    from cagefree.agents.mlp_policy import MLPPolicy
    from cagefree.agents.sb3 import SB3Agent
    from cagefree.training import train
    from cagefree.training.sb3 import policy_arrays

    env_id = "cagefree/PedestrianCrossing-v0"
    hp = tmp_path / "sac.yml"
    hp.write_text(yaml.safe_dump({env_id: {"n_timesteps": 32, "policy": "MlpPolicy", "n_envs": 1,
                                           "learning_starts": 8, "batch_size": 8,
                                           "policy_kwargs": "dict(net_arch=[16, 16])"}}))
    _, path = train(env_id, "sac", seed=0, out=tmp_path, hyperparams_path=hp, progress=False)
    layout, arrays = policy_arrays(path)
    assert layout["kind"] == "squashed_gaussian" and layout["hidden_layers"] == 2
    sb3 = SB3Agent.load(path)
    exported = MLPPolicy(layout, arrays, sb3.observation_space, sb3.action_space)
    env = gym.make(env_id)
    observations = [env.reset(seed=1)[0]] + [env.step(env.action_space.sample())[0] for _ in range(5)]
    for obs in observations:
        np.testing.assert_allclose(exported.act(obs), sb3.act(obs), atol=1e-5)
