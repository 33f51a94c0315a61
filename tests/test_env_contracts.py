"""Contracts every env keeps (issue 17): highway-env's keys validated, highway resets seeded, one meaning of
``info["cost"]``, no per-step history without rendering, clear ETH/UCY data errors."""
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import cagefree  # noqa: F401  (registers the ids)
from cagefree.models import crowd_navigation as cn

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "eth_ucy"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="ETH/UCY files not at ../shared/data/eth_ucy")
FAST, CROSSING = "cagefree/HighwayFast-v0", "cagefree/HighwayIntersection-v0"


def _needs_highway():
    pytest.importorskip("highway_env")


# -- 1. highway-env's keys ---------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id, config, match", [
    (FAST, {"collision_reward": float("nan")}, r"collision_reward.*nan.*finite"),
    (FAST, {"duration": 0}, r"duration.*0.*> 0"),
    (FAST, {"duration": 1e9}, r"duration.*<= 3600"),
    (FAST, {"lanes_count": 2.5}, r"lanes_count.*2\.5.*integer"),
    (FAST, {"vehicles_count": 10**6}, r"vehicles_count.*1000000.*<= 100"),
    (FAST, {"policy_frequency": 0}, r"policy_frequency.*>= 1"),
    (FAST, {"simulation_frequency": 5, "policy_frequency": 2}, r"simulation_frequency.*5.*multiple.*policy_frequency"),
    (FAST, {"simulation_frequency": 10**4}, r"simulation_frequency.*<= 100"),
    (FAST, {"reward_speed_range": [30, 20]}, r"reward_speed_range.*increasing"),
    (FAST, {"normalize_reward": 1}, r"normalize_reward.*true or false"),
    (FAST, {"normalize_reward": True, "collision_reward": 0.5}, r"normalize_reward.*must differ"),
    (FAST, {"initial_lane_id": 3}, r"initial_lane_id.*3.*lanes_count=3"),
    (FAST, {"controlled_vehicles": 2}, r"controlled_vehicles.*<= 1"),
    (FAST, {"other_vehicles_type": "os.path"}, r"other_vehicles_type.*Vehicle subclass"),
    (FAST, {"screen_width": 10**6}, r"screen_width.*<= 4096"),
    (CROSSING, {"destination": "o0"}, r"destination.*'o0'.*one of"),
    (CROSSING, {"spawn_probability": 1.5}, r"spawn_probability.*<= 1"),
    (CROSSING, {"initial_vehicle_count": -1}, r"initial_vehicle_count.*>= 0"),
    (CROSSING, {"normalize_reward": True, "collision_reward": 1}, r"normalize_reward.*must differ"),
])
def test_bad_highway_env_values_raise_naming_key_value_and_range(env_id, config, match):
    _needs_highway()
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, config=config)


@pytest.mark.parametrize("env_id", [FAST, CROSSING])
def test_every_highway_env_key_of_our_ids_has_a_validator(env_id):
    """A key highway-env adds in a new version is rejected (not passed through unchecked) until it has a row."""
    _needs_highway()
    from cagefree.envs.highway import HIGHWAY_KEYS
    from cagefree.models.highway import ADAPTER_SET_KEYS

    env = gym.make(env_id)
    defaults = env.unwrapped._highway_class().default_config()
    assert set(defaults) - ADAPTER_SET_KEYS <= set(HIGHWAY_KEYS)
    env.close()


def test_good_highway_env_values_pass_and_the_time_stays_in_the_observation_space():
    """duration 2.5 s at 1 Hz: highway-env runs 3 steps (t = 3 s) and the observation's time bound covers it;
    ints stay ints for int keys given as integral floats."""
    _needs_highway()
    env = gym.make(FAST, config={"duration": 2.5, "lanes_count": 2.0, "vehicles_count": 3, "policy_frequency": 1})
    assert env.unwrapped.highway.unwrapped.config["lanes_count"] == 2
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.zeros(2))
        steps += 1
        assert env.observation_space.contains(obs), obs[-1]
        assert np.isfinite(reward)
        if terminated or truncated:
            break
    assert steps <= 3
    env.close()


# -- 2. highway resets are seeded ------------------------------------------------------------------------
def _rollout(env, seed: int, steps: int = 3):
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(np.array([0.3, 0.1]))
        out.append((obs, {**info, "reward": reward}))
        if terminated or truncated:
            break
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for (obs_a, info_a), (obs_b, info_b) in zip(a, b):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert set(info_a) == set(info_b)
        for key in info_a:
            np.testing.assert_equal(info_a[key], info_b[key], err_msg=key)


@pytest.mark.parametrize("env_id", [FAST, CROSSING])
def test_highway_same_seed_gives_the_same_reset_obs_info_and_steps(env_id):
    _needs_highway()
    first = _rollout(gym.make(env_id), 3)
    env = gym.make(env_id)
    env.reset(seed=11)
    env.step(np.ones(2))
    _assert_same(first, _rollout(env, 3))


def test_highway_fast_episode_does_not_depend_on_an_intersection_run_before():
    """intersection-v2's reset overwrites the drivers' class constants process-wide."""
    _needs_highway()
    before = _rollout(gym.make(FAST), 3, steps=6)
    gym.make(CROSSING).reset(seed=0)
    _assert_same(before, _rollout(gym.make(FAST), 3, steps=6))


# -- 3. info["cost"]: the step's constraint cost ---------------------------------------------------------
CHEAP = {"cagefree/CrowdNavigation-v0": {"synthetic_pedestrians": 5},
         "cagefree/CrowdIntersection-v0": None,
         "cagefree/ObjectManipulation-v0": None,
         "cagefree/ObjectManipulationBelief-v0": None,
         "cagefree/PedestrianCrossing-v0": None,
         "cagefree/RangeOnlyTracking-v0": None,
         "cagefree/RangeOnlyTrackingBelief-v0": None,
         "cagefree/MotionCommunication-v0": None,
         "cagefree/MotionCommunicationBelief-v0": None,
         FAST: {"vehicles_count": 5}, CROSSING: None}


# BeliefWrapper passes the base env's info through (no filter reports a "cost"); one belief id checks that, the
# other two compile their filters for ~15 s each (they pass too)
SLOW_BELIEF = ("cagefree/ObjectManipulationBelief-v0", "cagefree/MotionCommunicationBelief-v0")


def test_the_cost_table_covers_every_registered_id():
    assert set(CHEAP) == {i for i in gym.registry if i.startswith("cagefree/")}


@pytest.mark.parametrize("env_id", sorted(set(CHEAP) - set(SLOW_BELIEF)))
def test_every_step_info_has_a_constraint_cost(env_id):
    if "Highway" in env_id:
        _needs_highway()
    env = gym.make(env_id, config=CHEAP[env_id])
    env.action_space.seed(0)
    _, info = env.reset(seed=0)
    assert info["cost"] in (0.0, 1.0)
    for _ in range(3):
        *_, terminated, truncated, info = env.step(env.action_space.sample())
        assert isinstance(info["cost"], float) and info["cost"] in (0.0, 1.0)
        if terminated or truncated:
            break
    env.close()


def test_constraint_cost_is_the_collision_or_crash():
    _needs_highway()
    crowd = gym.make("cagefree/CrowdIntersection-v0")
    crowd.reset(seed=0)
    for _ in range(30):
        *_, info = crowd.step(np.zeros(2))
        assert info["cost"] == info["collision"]
    highway = gym.make(FAST, config={"vehicles_count": 5})
    highway.reset(seed=0)
    while True:
        *_, terminated, truncated, info = highway.step(np.array([1.0, 1.0]))  # full throttle, full lock
        assert info["cost"] == float(info["crashed"]) and info["stage_cost"] > 0.0
        if terminated or truncated:
            break
    assert highway.unwrapped.episode_metrics["cost"] == ("stage_cost", "sum")


# -- 4. no per-step history without rendering ------------------------------------------------------------
def _sizes(env) -> dict[str, int]:
    return {k: len(v) for k, v in vars(env.unwrapped).items() if isinstance(v, list | tuple | dict | set)
            or hasattr(v, "maxlen")}


@pytest.mark.parametrize("env_id, config", [
    ("cagefree/RangeOnlyTracking-v0", {"max_steps": 300}),
    ("cagefree/PedestrianCrossing-v0", {"max_steps": 300}),
    ("cagefree/ObjectManipulation-v0", {"max_steps": 300}),
    ("cagefree/CrowdIntersection-v0", None),
])
def test_no_per_step_history_without_render_mode(env_id, config):
    env = gym.make(env_id, config=config)
    env.reset(seed=0)
    steps = env.unwrapped.params.max_steps if config else 250
    sizes = {}
    for k in range(1, steps):
        *_, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        if k == 10:
            sizes = _sizes(env)
        if terminated or truncated:
            break
    assert k >= 99 and _sizes(env) == sizes  # 100 steps: the whole crowd episode


@pytest.mark.parametrize("env_id", ["cagefree/RangeOnlyTracking-v0", "cagefree/PedestrianCrossing-v0",
                                    "cagefree/ObjectManipulation-v0", "cagefree/CrowdIntersection-v0"])
def test_rendering_still_draws_the_path(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(8):
        env.step(env.action_space.high)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == first.shape and (frame != first).any()
    assert len(env.unwrapped.__dict__.get("_path", env.unwrapped.__dict__.get("_trajectory"))) == 9
    env.close()


# -- 5. ETH/UCY data files --------------------------------------------------------------------------------
def _eth_folder(tmp_path, content: bytes) -> Path:
    folder = tmp_path / "raw" / "eth" / "test"
    folder.mkdir(parents=True)
    (folder / "biwi_eth.txt").write_bytes(content)
    return tmp_path


def test_a_binary_data_file_names_the_file_and_the_format(tmp_path):
    from cagefree.predictors import load_file, load_scene

    root = _eth_folder(tmp_path, b"\x89PNG\r\n\x1a\n\xff\xfe\x00binary")
    path = root / "raw" / "eth" / "test" / "biwi_eth.txt"
    for load in (lambda: load_file(path), lambda: load_scene(root, "eth"),
                 lambda: gym.make("cagefree/CrowdNavigation-v0", config={"scene": "eth", "data_dir": str(root)})):
        with pytest.raises(ValueError, match=r"biwi_eth\.txt.*not a text file.*frame_id, ped_id, x, y"):
            load()


@needs_data
def test_data_dir_as_a_path_and_from_the_environment(monkeypatch):
    env = gym.make("cagefree/CrowdNavigation-v0", config={"scene": "hotel", "data_dir": DATA})
    assert env.unwrapped.params.data_dir == str(DATA)
    obs, _ = env.reset(seed=0)
    monkeypatch.setenv(cn.DATA_ENV, str(DATA))
    from_env = gym.make("cagefree/CrowdNavigation-v0", config={"scene": "hotel"})
    assert from_env.unwrapped.params.data_dir == str(DATA)
    np.testing.assert_array_equal(from_env.reset(seed=0)[0], obs)
    assert from_env.unwrapped.data_fingerprint == env.unwrapped.data_fingerprint


def test_without_data_dir_or_environment_the_error_names_both(monkeypatch, tmp_path):
    monkeypatch.delenv(cn.DATA_ENV, raising=False)
    with pytest.raises(ValueError, match=r"data_dir.*CAGEFREE_DATA"):
        gym.make("cagefree/CrowdNavigation-v0", config={"scene": "eth"})
    assert cn.CrowdNavigationParams(data_dir=tmp_path).data_dir == str(tmp_path)
    with pytest.raises(ValueError, match="data_dir"):
        cn.CrowdNavigationParams(data_dir=3)
