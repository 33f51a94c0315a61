"""Every env parameter has a finite range, every count and ratio is bounded, and values at the bounds run."""
from __future__ import annotations

import dataclasses
import math
import typing

import gymnasium as gym
import numpy as np
import pytest

import cagefree
from cagefree.config import Bounds, Validated
from cagefree.models.crowd_synthetic import SyntheticCrowdParams, synthetic_crowd
from cagefree.models.highway import EgoParams, HighwayParams
from cagefree.models.manipulation import ManipulationParams
from cagefree.models.motion_communication import MotionCommunicationParams
from cagefree.models.pedestrian_crossing import PedestrianCrossingParams
from cagefree.models.target_tracking import TargetTrackingParams


def _params_classes() -> set[type]:
    """The Validated dataclasses an env id holds (``params`` and any other settings attribute)."""
    found = set()
    for env_id in [*cagefree.ENV_IDS, *cagefree.BELIEF_IDS]:
        env = gym.make(env_id).unwrapped
        found |= {type(v) for v in vars(env).values() if isinstance(v, Validated)}
        env.close()
    return found


def _numeric_leaves(tp) -> list[str]:
    """'int' / 'float' for each numeric entry kind of an annotation ('tuple' marks a variable length)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union or type(tp).__name__ == "UnionType":
        return [leaf for a in args if a is not type(None) for leaf in _numeric_leaves(a)]
    if origin is tuple:
        inner = [leaf for a in args if a is not Ellipsis for leaf in _numeric_leaves(a)]
        return inner + (["tuple"] if Ellipsis in args else [])
    return [tp.__name__] if tp in (int, float) else []


def test_every_numeric_field_has_a_finite_range():
    classes = _params_classes()
    assert {PedestrianCrossingParams, TargetTrackingParams, ManipulationParams, MotionCommunicationParams,
            HighwayParams, EgoParams, SyntheticCrowdParams} <= classes
    missing = []
    for cls in classes:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            leaves = _numeric_leaves(hints[f.name])
            b: Bounds = f.metadata.get("bounds", Bounds())
            lower = b.ge is not None or b.gt is not None
            upper = b.le is not None or b.lt is not None
            if {"int", "float"} & set(leaves) and not (b.choices is not None or lower and upper):
                missing.append(f"{cls.__name__}.{f.name}")
            if "tuple" in leaves and b.length is None and b.max_length is None:
                missing.append(f"{cls.__name__}.{f.name} (length)")
    assert not missing, f"fields without a finite range: {missing}"


@pytest.mark.parametrize("cls, config, field", [
    (PedestrianCrossingParams, {"robot_start": [1e39] * 4}, "robot_start"),
    (PedestrianCrossingParams, {"robot_start": [1e30] * 4}, "robot_start"),
    (PedestrianCrossingParams, {"noise_variance": [1e80] * 6}, "noise_variance"),
    (PedestrianCrossingParams, {"collision_power": 1e9}, "collision_power"),
    (PedestrianCrossingParams, {"action_high": [1e300] * 2}, "action_high"),
    (PedestrianCrossingParams, {"kl": 1e300}, "kl"),
    (ManipulationParams, {"friction": 1e9}, "friction"),
    (ManipulationParams, {"friction": 1e3}, "friction"),          # in range, but friction·dtc > mass
    (ManipulationParams, {"dtc": 1e-300}, "dtc"),
    (ManipulationParams, {"dt": 10.0, "dtc": 1e-4}, "dtc"),       # 100_000 sub-steps
    (ManipulationParams, {"max_steps": 10**9}, "max_steps"),
    (TargetTrackingParams, {"dtc": 1e-7}, "dtc"),
    (TargetTrackingParams, {"max_steps": 10**7}, "max_steps"),
    (MotionCommunicationParams, {"entropy_floor": 1e300}, "entropy_floor"),
    (MotionCommunicationParams, {"entropy_floor": 1e-300}, "entropy_floor"),
    (MotionCommunicationParams, {"waypoints_per_lap": 10**9}, "waypoints_per_lap"),
    (MotionCommunicationParams, {"lateral_actions": [0.0] * 200, "yaw_actions_deg": [0.0] * 200}, "lateral_actions"),
    (MotionCommunicationParams, {"codebook_semi_axes": [[1.0, 1.0]] * 101}, "codebook_semi_axes"),
    (HighwayParams, {"max_steps": 10**9}, "max_steps"),
    (EgoParams, {"simulation_frequency": 10**9}, "simulation_frequency"),
    (SyntheticCrowdParams, {"sim_dt": 1e-9}, "sim_dt"),
    (SyntheticCrowdParams, {"radius": 10.0, "repulsion_range": 0.01}, "repulsion_range"),
])
def test_fuzzer_values_raise_naming_the_field(cls, config, field):
    with pytest.raises(ValueError, match=field):
        cls(**config)


@pytest.mark.parametrize("config, fields", [
    ({"dto": 1e9}, "dto"),
    ({"dtc": 1e-300}, "dtc"),
    ({"dt": 1e-9}, "dt"),                        # far below dtc: no Euler step per env step
    ({"dt": 4.0, "dtc": 1e-4, "dto": 4.0}, "dtc"),  # 40_000 Euler steps per env step
    ({"dt": 5e-4, "dtc": 5e-4, "dto": 10.0}, "dto"),  # 20_000 env steps per measurement
    ({"num_observed": 10**9}, "num_observed"),
    ({"max_steps": 10**9}, "max_steps"),
])
def test_crowd_counts_and_ratios_raise_before_work(config, fields):
    with pytest.raises(ValueError, match=fields):
        gym.make("cagefree/CrowdNavigation-v0", config=config)


def test_large_ints_are_exact():
    assert TargetTrackingParams(layout_seed=2**63 - 1).layout_seed == 2**63 - 1
    with pytest.raises(ValueError, match="layout_seed"):
        TargetTrackingParams(layout_seed=2**63)


def _run(env_id: str, config: dict, steps: int = 3) -> None:
    env = gym.make(env_id, config=config)
    env.action_space.seed(0)
    obs, _ = env.reset(seed=0)
    for _ in range(steps):
        assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs), (env_id, config, obs)
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert math.isfinite(reward), (env_id, config, reward)
        if terminated or truncated:
            obs, _ = env.reset()
    assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs), (env_id, config, obs)
    env.close()


EXTREMES = [
    ("cagefree/PedestrianCrossing-v0", {"robot_start": [1e4, -1e4, 1e4, -1e4], "pedestrian_start_low": [-1e4] * 2,
                                        "pedestrian_start_high": [1e4] * 2, "pedestrian_velocity": [100, -100],
                                        "action_low": [-1e3] * 2, "action_high": [1e3] * 2, "dt": 10.0}),
    ("cagefree/PedestrianCrossing-v0", {"robot_start": [4.0, -4.0, 0.0, 0.0], "collision_weight": 1e6,
                                        "collision_offset": 0.1, "collision_scale": 100.0, "collision_power": 20.0,
                                        "noise_variance": [1e4] * 6, "tracking_weights": [1e6] * 4,
                                        "control_weights": [1e6] * 2, "kl": 1e3, "kl_horizon": 1}),
    ("cagefree/PedestrianCrossing-v0", {"noise_variance": [1e-300] * 6, "max_steps": 10**6}),
    ("cagefree/RangeOnlyTracking-v0", {"robot_start": [1e4, -1e4], "u_max": 1e3, "target_diffusion": 1e4,
                                       "dt": 10.0, "dtc": 1e-3, "group_corners": [[-1e4, 1e4]],
                                       "group_width": 1e4, "control_cost": 1e6, "max_steps": 10**6}),
    ("cagefree/ObjectManipulation-v0", {"friction": 1e4, "mass": 1e4, "moment": 1e6, "u_max": 1e3,
                                        "start": [1e4, -1e4, 1e4, 1e4, -1e4, 1e4], "state_cost": [1e6] * 11,
                                        "control_cost": 1e6, "sensor_noise": [1e4] * 9}),
    ("cagefree/ObjectManipulation-v0", {"mass": 0.01, "moment": 1e-4, "u_max": 1e3, "plate_width": 0.01,
                                        "plate_height": 0.01, "attachment": [0.005, -0.005], "dt": 1.0,
                                        "dtc": 1e-4, "friction": 0.0}),      # 10_000 sub-steps
    ("cagefree/CrowdNavigation-v0", {"dt": 10.0, "dtc": 1e-3, "dto": 10.0, "control_limit": 1e3,
                                     "position_weight": 1e6, "control_weight": 1e6, "collision_weight": 1e6,
                                     "terminal_weight": 1e6, "goal_noise": 1e3, "num_observed": 1000}),
    ("cagefree/CrowdNavigation-v0", {"dt": 1e-3, "dtc": 1e-3, "dto": 10.0, "collision_scale": 1e-4}),
    ("cagefree/CrowdIntersection-v0", {"crossing_velocity": [100, -100], "crossing_velocity_var": [1e4] * 2,
                                       "crossing_start": [1e4, -1e4], "collision_scale": 1e4}),
    ("cagefree/MotionCommunication-v0", {"entropy_floor": 1e-30, "measurement_noise_var": [1e6] * 2,
                                         "initial_distance": 1e3, "dt": 1e4,
                                         "lateral_actions": [-100.0, 100.0], "yaw_actions_deg": [-360, 360]}),
    ("cagefree/MotionCommunication-v0", {"entropy_floor": 1.0, "codebook_semi_axes": [[100.0, 100.0], [1e-3, 1e-3]],
                                         "waypoints_per_lap": 1000, "image_width": 100_000, "image_height": 1,
                                         "process_noise_position": [1e4] * 3}),
    ("cagefree/HighwayFast-v0", {"collision_weight": 1e6, "collision_length": 0.01, "collision_width": 0.01, "softmin_temperature": 1e-3,
                                 "tracking_weight": 1e6, "speed_weight": 1e6, "target_speed": 1e3,
                                 "control_weights": [1e6, 1e6], "reference_spacing": 1e3, "reference_points": 100,
                                 "lateral_weight": 1e6}),
]


@pytest.mark.parametrize("env_id, config", EXTREMES, ids=[f"{i}-{k}" for k, (i, _) in enumerate(EXTREMES)])
def test_values_at_the_bounds_run_finite(env_id, config):
    _run(env_id, config)


def test_synthetic_crowd_at_its_bounds_is_finite_or_nan():
    p = SyntheticCrowdParams(num_pedestrians=50, radius=1.0, repulsion_range=0.02, repulsion=1e3,
                             relaxation_time=0.01, max_speed_factor=10.0, speed_clip=(20.0, 20.0), sim_dt=0.01)
    tracks = synthetic_crowd(np.random.default_rng(0), p, steps=2, dt=0.4, history=1)
    present = ~np.isnan(tracks)
    assert np.all(np.isfinite(tracks[present]))


@pytest.mark.parametrize("env_id, old", [("cagefree/RangeOnlyTracking-v0", "dto"),
                                         ("cagefree/ObjectManipulation-v0", "dto"),
                                         ("cagefree/MotionCommunication-v0", "step_duration")])
def test_a_renamed_key_raises_naming_the_new_one(env_id, old):
    with pytest.raises(ValueError, match=f"'{old}' was renamed to 'dt'"):
        gym.make(env_id, config={old: 0.2})
    gym.make(env_id, config={"dt": 0.2}).close()
