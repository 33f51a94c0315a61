"""The JAX-native trainer (rejax on the functional envs), its policy files, and the shipped baselines."""
from __future__ import annotations

import json
import zipfile

import gymnasium as gym
import jax
import numpy as np
import pytest
import yaml

pytest.importorskip("rejax")

import cagefree  # noqa: E402,F401
from cagefree import agents, baselines  # noqa: E402
from cagefree.agents.mlp_policy import MLPPolicy  # noqa: E402
from cagefree.training import functional as fn  # noqa: E402
from cagefree.training.cli import MAX_SHIPPED_BYTES, main as train_main  # noqa: E402
from cagefree.training.curves import Curve  # noqa: E402

ENV_ID = "cagefree/PedestrianCrossing-v0"
TINY = {"ppo": {"total_timesteps": 64, "eval_freq": 32, "num_envs": 4, "num_steps": 8, "num_epochs": 1,
                "num_minibatches": 2, "normalize_observations": True, "normalize_rewards": True,
                "agent_kwargs": {"hidden_layer_sizes": [8, 8], "activation": "tanh"}},
        "sac": {"total_timesteps": 32, "eval_freq": 16, "num_envs": 4, "num_epochs": 1, "buffer_size": 256,
                "fill_buffer": 8, "batch_size": 8, "normalize_observations": True,
                "agent_kwargs": {"hidden_layer_sizes": [8, 8], "activation": "relu"}}}


def tiny_recipe(tmp_path, algo: str, **changes) -> str:
    path = tmp_path / f"{algo}.yml"
    path.write_text(yaml.safe_dump({ENV_ID: {**TINY[algo], **changes}}))
    return str(path)


_RUNS: dict[str, tuple] = {}


def tiny_run(algo: str, tmp_path_factory):
    """Two seeds of a tiny run, trained together (once per algorithm for the whole module)."""
    if algo not in _RUNS:
        tmp = tmp_path_factory.mktemp(algo)
        _RUNS[algo] = (*fn.train_functional(ENV_ID, algo, seeds=(0, 1), recipe_path=tiny_recipe(tmp, algo),
                                            eval_episodes=2, progress=False), tmp)
    return _RUNS[algo]


@pytest.fixture(scope="module", params=["ppo", "sac"])
def trained(request, tmp_path_factory):
    """(algo, rejax algorithm, train states, curve, info, folder) of a tiny two-seed run."""
    return (request.param, *tiny_run(request.param, tmp_path_factory))


def test_recipes_validate_keys_ids_and_budgets(tmp_path):
    for algo in fn.ALGORITHMS:
        for env_id in yaml.safe_load((cagefree.config.CONFIG_DIR / "jax" / f"{algo}.yml").read_text()):
            fn.recipe(env_id, algo)  # every shipped recipe is valid
    with pytest.raises(ValueError, match="unknown ppo recipe key.*'num_env'"):
        fn.recipe(ENV_ID, "ppo", tiny_recipe(tmp_path, "ppo", num_env=3))
    with pytest.raises(ValueError, match="eval_freq must be an integer >= 1, got 0"):
        fn.recipe(ENV_ID, "ppo", tiny_recipe(tmp_path, "ppo", eval_freq=0))
    with pytest.raises(ValueError, match="no ppo recipe for 'cagefree/Nope-v0'.*PedestrianCrossing"):
        fn.recipe("cagefree/Nope-v0", "ppo")
    with pytest.raises(ValueError, match="algo must be one of"):
        fn.recipe(ENV_ID, "dqn")
    with pytest.raises(ValueError, match="seeds must be distinct"):
        fn.train_functional(ENV_ID, "ppo", seeds=(1, 1), recipe_path=tiny_recipe(tmp_path, "ppo"))


def test_training_records_a_curve_per_seed_and_a_plateau_verdict(trained):
    algo, made, states, curve, info, _ = trained
    assert info["timesteps"] == TINY[algo]["total_timesteps"]
    assert curve.steps == [0, TINY[algo]["eval_freq"], 2 * TINY[algo]["eval_freq"]]
    assert np.asarray(curve.returns).shape == (2, 3) and np.all(np.isfinite(curve.returns))
    assert curve.wall_seconds[0] == 0.0 and np.all(np.diff(curve.wall_seconds) > 0)
    verdict = curve.plateau()
    assert set(verdict) == {"moved", "endpoint_moved", "spread", "reached"} and verdict["reached"] == (verdict["moved"] < verdict["spread"])
    seed0 = jax.tree.map(lambda x: np.asarray(x[0]), states.actor_ts.params)
    seed1 = jax.tree.map(lambda x: np.asarray(x[1]), states.actor_ts.params)
    assert not np.allclose(seed0["params"]["features"]["Dense_0"]["kernel"], seed1["params"]["features"]["Dense_0"]["kernel"])


def test_anneal_lr_falls_to_zero_over_the_whole_run_across_chunks(tmp_path):
    """anneal_lr: Adam's step count after the run equals ppo_updates (every chunk counted), where the linear
    schedule reaches 0; without it rejax's constant rate is kept. A non-boolean value is refused."""
    import optax

    recipe = tiny_recipe(tmp_path, "ppo", anneal_lr=True)
    made, states, curve, info = fn.train_functional(ENV_ID, "ppo", seeds=(0,), timesteps=96, recipe_path=recipe,
                                                    eval_episodes=1, progress=False)
    updates = fn.ppo_updates(fn.recipe(ENV_ID, "ppo", recipe), 96)
    assert updates == 3 * 1 * 1 * 2 and len(curve.steps) == 4  # 3 chunks of ceil(32 / 32) iterations
    counts = [int(np.asarray(x).ravel()[0]) for x in jax.tree.leaves(states.actor_ts.opt_state)
              if np.asarray(x).dtype == np.int32]
    assert counts and set(counts) == {updates}
    schedule = optax.linear_schedule(made.learning_rate, 0.0, made.lr_decay_updates)
    assert float(schedule(updates)) == 0.0 and float(schedule(updates // 2)) > 0.0
    assert not hasattr(fn.build(ENV_ID, "ppo", TINY["ppo"])[0], "lr_decay_updates")
    with pytest.raises(ValueError, match="anneal_lr must be true or false, got 'yes'"):
        fn.recipe(ENV_ID, "ppo", tiny_recipe(tmp_path, "ppo", anneal_lr="yes"))
    with pytest.raises(ValueError, match="unknown sac recipe key"):
        fn.recipe(ENV_ID, "sac", tiny_recipe(tmp_path, "sac", anneal_lr=True))


def test_plateau_compares_the_last_fifth_with_the_seed_spread():
    flat = Curve([0, 1], [0, 50, 80, 100], [0, 1, 2, 3], [[-9, -1, -1.0, -1.1], [-9, -2, -2.0, -2.1]])
    assert flat.plateau()["reached"] and flat.plateau()["moved"] == pytest.approx(0.1)
    rising = Curve([0, 1], [0, 50, 80, 100], [0, 1, 2, 3], [[-9, -5, -4.0, -1.0], [-9, -5, -4.0, -1.2]])
    assert not rising.plateau()["reached"]


def test_plateau_fits_a_line_so_one_noisy_evaluation_does_not_decide():
    """Last fifth = steps 80..100 (6 evaluations). A flat but noisy curve whose last evaluation happens to sit 1.0
    below the first (spread 0.5) has an end-point difference of 1.0 but a trend of 0.43; a steady rise of 2 fails."""
    steps = [0, 40, 80, 84, 88, 92, 96, 100]
    noisy = np.array([-20, -5, -1.0, -1.5, -0.5, -1.5, -0.5, -2.0])
    flat = Curve([0, 1], steps, list(range(8)), [list(noisy + 0.5), list(noisy - 0.5)])
    verdict = flat.plateau()
    slope = np.polyfit(np.array(steps[2:], float), noisy[2:], 1)[0]
    assert verdict["endpoint_moved"] == pytest.approx(1.0) and verdict["spread"] == pytest.approx(0.5)
    assert verdict["moved"] == pytest.approx(abs(slope) * 20) == pytest.approx(3 / 7)
    assert verdict["reached"]
    ramp = np.array([-20, -5, -3.0, -2.6, -2.2, -1.8, -1.4, -1.0])
    rising = Curve([0, 1], steps, list(range(8)), [list(ramp + 0.5), list(ramp - 0.5)])
    assert rising.plateau()["moved"] == pytest.approx(2.0) and not rising.plateau()["reached"]


def test_seeds_trained_apart_share_one_curve_in_every_sidecar(tmp_path):
    from cagefree.training.curves import merge_seed_sidecars

    paths = []
    for seed, returns in ((0, [-5.0, -2.0, -1.0]), (3, [-6.0, -3.0, -2.0])):
        path = tmp_path / f"s{seed}.zip"
        path.write_bytes(b"")
        path.with_suffix(".json").write_text(json.dumps({"seed": seed, "train_seconds": 2.0, "curve": {
            "seeds": [seed], "steps": [0, 10, 20], "wall_seconds": [0.0, 1.0, 2.0], "returns": [returns]}}))
        paths.append(path)
    merge_seed_sidecars(paths, [0, 3])
    merge_seed_sidecars(paths, [0, 3])  # idempotent: each sidecar keeps its own seed's curve
    for path in paths:
        meta = json.loads(path.with_suffix(".json").read_text())
        assert meta["seeds"] == [0, 3] and meta["curve"]["returns"] == [[-5.0, -2.0, -1.0], [-6.0, -3.0, -2.0]]
        assert meta["curve"]["wall_seconds"] == [0.0, 2.0, 4.0] and meta["train_seconds_all_seeds"] == 4.0
        assert meta["plateau"]["reached"] is False  # moved 1.0 over the last fifth, spread 0.5


def test_a_saved_policy_acts_as_the_trainer_evaluated_it(trained, tmp_path):
    """MLPPolicy (NumPy, no JAX or rejax) gives the trainer's deterministic action on normalised observations."""
    algo, made, states, curve, info, _ = trained
    layout, arrays = fn.policy_arrays(made, states, 1)
    path = fn.save_policy(tmp_path / "p", layout, arrays, {"env_id": ENV_ID, "algo": algo, **fn.gym_space_json(made)})
    env = gym.make(ENV_ID)
    agent = MLPPolicy.load(path, env)
    obs = np.random.default_rng(0).normal(size=(6, *env.observation_space.shape)).astype(np.float32) * 3
    seed1 = jax.tree.map(lambda x: x[1], states)
    normalised = made.normalize_obs(seed1.obs_rms_state, obs)
    expected = np.asarray(fn._mode(made.actor, seed1.actor_ts.params, normalised))
    got = np.stack([agent.act(o) for o in obs])
    np.testing.assert_allclose(got, expected, atol=2e-5)
    assert all(env.action_space.contains(a) for a in got)
    with zipfile.ZipFile(path) as archive:
        assert sorted(archive.namelist()) == ["policy.json", "policy.npz"]


def test_policy_files_are_verified_and_checked_against_the_env(trained, tmp_path):
    algo, made, states, *_ = trained
    layout, arrays = fn.policy_arrays(made, states, 0)
    meta = {"env_id": ENV_ID, "algo": algo, **fn.gym_space_json(made)}
    path = fn.save_policy(tmp_path / "p", layout, arrays, meta)
    tampered = bytearray(path.read_bytes())
    tampered[-30] ^= 1
    path.write_bytes(bytes(tampered))
    with pytest.raises(ValueError, match="sha256"):
        MLPPolicy.load(path)
    path = fn.save_policy(tmp_path / "q", layout, arrays, meta)
    with pytest.raises(ValueError, match="observation space"):
        MLPPolicy.load(path, gym.make("cagefree/CrowdIntersection-v0"))
    broken_states = jax.tree.map(lambda x: x * np.nan if x.dtype.kind == "f" else x, states)
    with pytest.raises(ValueError, match="not finite .training diverged"):
        fn.policy_arrays(made, broken_states, 0)
    short = {k: v for k, v in arrays.items() if k != "head_bias"}
    with pytest.raises(ValueError, match="lacks the weights"):
        MLPPolicy.load(fn.save_policy(tmp_path / "r", layout, short, meta))
    with pytest.raises(ValueError, match="kind='beta'"):
        MLPPolicy.load(fn.save_policy(tmp_path / "s", {**layout, "kind": "beta"}, arrays, meta))


def test_a_categorical_policy_takes_the_most_likely_action():
    obs_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    kernel = np.eye(3, 4, dtype=np.float32)
    arrays = {"head_kernel": kernel, "head_bias": np.zeros(4, np.float32), "obs_mean": np.zeros(3, np.float32),
              "obs_var": np.ones(3, np.float32)}
    agent = MLPPolicy({"kind": "categorical", "activation": "tanh", "hidden_layers": 0}, arrays, obs_space,
                      gym.spaces.Discrete(4))
    assert agent.act(np.array([0.1, 2.0, -1.0], np.float32)) == 1
    with pytest.raises(ValueError, match="categorical policy cannot act"):
        MLPPolicy({"kind": "categorical", "activation": "tanh", "hidden_layers": 0}, arrays, obs_space,
                  gym.spaces.Box(-1, 1, (4,)))


@pytest.fixture(scope="module")
def trained_ppo(tmp_path_factory):
    return tiny_run("ppo", tmp_path_factory)


def test_train_command_saves_every_seed_and_ships_seed_0(tmp_path, trained_ppo):
    """The command's seed 0 has the weights of the same recipe and seeds trained in the fixture (evaluations
    draw no training randomness), so this is also the determinism check."""
    recipe = tiny_recipe(tmp_path, "ppo")
    code = train_main(["--env", ENV_ID, "--algo", "ppo", "--hyperparams", recipe, "--seeds", "0", "1", "--out",
                       str(tmp_path / "models"), "--ship", "--baselines", str(tmp_path / "shipped"), "--figures",
                       str(tmp_path / "figs"), "--no-progress"])
    assert code == 0
    assert sorted(p.name for p in (tmp_path / "models").glob("*.zip")) == [
        "PedestrianCrossing-v0_ppo_seed0.zip", "PedestrianCrossing-v0_ppo_seed1.zip"]
    shipped = baselines.available(tmp_path / "shipped")
    assert list(shipped) == [(ENV_ID, "ppo")]
    meta = json.loads(shipped[(ENV_ID, "ppo")].with_suffix(".json").read_text())
    assert meta["seed"] == 0 and meta["seeds"] == [0, 1] and meta["trainer"] == "jax" and meta["timesteps"] == 64
    assert np.asarray(meta["curve"]["returns"]).shape == (2, 3) and (tmp_path / "figs" / "PedestrianCrossing-v0.png").is_file()
    layout, arrays = fn.policy_arrays(trained_ppo[0], trained_ppo[1], 0)
    again = fn.save_policy(tmp_path / "again", layout, arrays, {})
    assert again.read_bytes() == shipped[(ENV_ID, "ppo")].read_bytes()  # same seeds, same policy bytes
    agent = agents.make("ppo", gym.make(ENV_ID), path=str(shipped[(ENV_ID, "ppo")]))
    obs, _ = gym.make(ENV_ID).reset(seed=0)
    assert gym.make(ENV_ID).action_space.contains(agent.act(obs))
    with pytest.raises(SystemExit):
        train_main(["--env", ENV_ID, "--seeds", "1", "--ship"])


def test_an_id_without_a_shipped_policy_names_the_training_command(tmp_path):
    with pytest.raises(ValueError, match="cagefree train --env cagefree/PedestrianCrossing-v0 --algo ppo --ship"):
        baselines.policy_path("cagefree/PedestrianCrossing-v0", "ppo", tmp_path)
    with pytest.raises(ValueError, match="has no spec id"):
        baselines.env_id_of(gym.Env())


def test_the_policy_of_an_env_config_is_picked_by_the_env(trained, tmp_path):
    """Two shipped policies of one id: the default-config one for a default env, the specific one otherwise."""
    algo, made, states, *_ = trained
    layout, arrays = fn.policy_arrays(made, states, 0)
    spaces = fn.gym_space_json(made)
    for stem, config in (("default", {}), ("kl", {"kl": 7.78})):
        fn.save_policy(tmp_path / stem, layout, arrays, {"env_id": ENV_ID, "algo": algo, "env_config": config, **spaces})
    assert baselines.available(tmp_path) == {(ENV_ID, algo): tmp_path / "default.zip"}
    assert baselines.policy_path(ENV_ID, algo, tmp_path, gym.make(ENV_ID)) == tmp_path / "default.zip"
    assert baselines.policy_path(ENV_ID, algo, tmp_path, gym.make(ENV_ID, config={"kl": 7.78})) == tmp_path / "kl.zip"
    assert baselines.variant_name({"reward": "crowdnav", "kl": 7.78}) == "_kl-7.78_reward-crowdnav"


def test_a_policy_trained_with_an_env_config_refuses_another(trained, tmp_path):
    algo, made, states, *_ = trained
    layout, arrays = fn.policy_arrays(made, states, 0)
    path = fn.save_policy(tmp_path / "p", layout, arrays, {"env_id": ENV_ID, "algo": algo, "env_config": {"kl": 7.78},
                                                        **fn.gym_space_json(made)})
    with pytest.raises(ValueError, match=r"trained with kl=7.78, but this env has kl="):
        baselines.load(algo, gym.make(ENV_ID), path)
    assert isinstance(baselines.load(algo, gym.make(ENV_ID, config={"kl": 7.78}), path), MLPPolicy)
    with pytest.raises(ValueError, match=f"is a '{algo}' policy"):
        baselines.load("sac" if algo == "ppo" else "ppo", gym.make(ENV_ID, config={"kl": 7.78}), path)


@pytest.mark.parametrize("path", [path for _, path in baselines.shipped()], ids=lambda p: p.stem)
def test_every_shipped_baseline_is_small_verified_and_acts(path):
    """Each shipped policy: at most 1 MB, seed 0 of >= 3 seeds with their curves, and agents.make(algo, env)
    on an env made with its config loads exactly it and acts inside the action space."""
    assert path.stat().st_size <= MAX_SHIPPED_BYTES
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["seed"] == 0 and len(meta["seeds"]) >= 3 and meta["timesteps"] >= 1
    assert np.asarray(meta["curve"]["returns"]).shape[0] == len(meta["seeds"])
    env = gym.make(meta["env_id"], config=meta.get("env_config") or None)
    assert baselines.policy_path(meta["env_id"], meta["algo"], env=env) == path
    agent = agents.make(meta["algo"], env)
    obs, info = env.reset(seed=1_000_000)
    for _ in range(3):
        action = agent.act(obs, info)
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
