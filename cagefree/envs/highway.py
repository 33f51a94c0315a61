"""highway-env scenes as envs our trajectory planners drive: ``cagefree/HighwayFast-v0`` (``highway-fast-v0``)
and ``cagefree/HighwayIntersection-v0`` (``intersection-v2``).

The adapter configures highway-env through highway-env's own config: continuous (throttle, steering) actions
in [-1, 1]² and an absolute, unnormalised ``Kinematics`` observation of the ``vehicles`` nearest vehicles
(the ego first). ``gym.make(id, config={...})`` passes highway-env's keys to highway-env and the keys of
``cagefree.models.highway.HighwayParams`` to the adapter; anything else raises ``ValueError`` (as does a
highway-env ``action`` or ``observation`` dict: the adapter sets them from its own ``action`` and
``observation`` options, below). Every highway-env key is checked before highway-env
sees it (``HIGHWAY_KEYS``: type, finiteness, range); a bad value raises ``ValueError`` naming the key, the
value and what is allowed. highway-env itself is not copied: its envs, roads and IDM/MOBIL drivers run
unchanged.

Observation ((7 × vehicles) + 2K + 1,) float32: the Kinematics rows (presence, x, y, vx, vy, cos h, sin h),
then K = ``reference_points`` points of the ego's route (m, every ``reference_spacing`` m from one spacing
behind the ego: along its lane and, in the intersection, along the lanes to its destination, fixed at
reset), then time (s). Reward and termination are highway-env's own; episodes are truncated after
⌈duration · policy_frequency⌉ steps (highway-env's ``duration``, without its float drift) or ``max_steps``.
``info`` adds ``cost`` (the constraint cost as in Safety-Gymnasium: 1.0 when the ego has crashed, else 0.0),
``stage_cost`` (our stage cost, the planners' objective; the ``cost`` episode metric is its sum), ``state``
(the planners' state) and ``is_success`` at the end (not crashed, and arrived where highway-env defines it, at
the episode's destination where there is one). The reset info's ``action`` is the zero action (highway-env
reports an unseeded random sample there).
The planners' model is ``env.unwrapped.model`` (``cagefree.models.highway.HighwayModel``).

Options for learned policies (adapter keys; the planners need the defaults, and ``env.unwrapped.model``
raises ``ValueError`` naming the option otherwise):

- ``observation="absolute"`` (default): the observation above. ``"relative"``: highway-env's own observation,
  as its SB3 recipes train on: the id's own ``Kinematics`` config (highway-fast-v0: highway-env's default
  features presence, x, y, vx, vy and ranges; intersection-v2: its 7 features and ±100 m, ±20 m/s ranges) made
  relative and normalised (``absolute: False, normalize: True, clip: True``), ``vehicles`` rows, flattened to
  (vehicles × features,) float32 in [-1, 1] (clipped by highway-env, so the Box is [-1, 1], tighter than the
  unbounded one highway-env declares). The ego row keeps absolute coordinates scaled by the ranges, the
  others are relative to the ego. No route points and no time.
- ``action="continuous"`` (default): (throttle, steering) in [-1, 1]² as above. ``"discrete_meta"``:
  highway-env's ``DiscreteMetaAction`` (``Discrete(5)``: LANE_LEFT, IDLE, LANE_RIGHT, FASTER, SLOWER); the
  ``stage_cost``'s control term then uses the ego controller's last (acceleration, steering), mapped to [-1, 1].

``info`` (``state``, ``cost``, ``stage_cost``, ``crashed``, ``speed``, ...) is computed from the true scene in
every mode: the same seed and actions give the same ``info`` whatever the ``observation``.
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.agents.base import BaseAgent
from cagefree.config import Bounds, coerce
from cagefree.envs._base import CagefreeEnv
from cagefree.models import highway as hw

_FLOAT, _BOOL = (float, Bounds()), (bool, Bounds())
# highway-env's keys of our two ids as the adapter accepts them: (annotation, bounds) as
# ``cagefree.config.coerce`` checks them (floats finite). The bounds are ours: wide for any use we know of,
# tight enough that an episode runs in bounded time and memory (highway-env places each new vehicle after all
# the others: quadratic in their number). A highway-env key without a row here (one a newer highway-env adds)
# is rejected, not passed through unchecked: an unchecked value is what gave NaN rewards, observations outside
# the space and unbounded loops; give it a row instead.
HIGHWAY_KEYS: dict[str, tuple[Any, Bounds]] = {
    "simulation_frequency": (int, Bounds(ge=1, le=100)),     # Hz, a multiple of policy_frequency
    "policy_frequency": (int, Bounds(ge=1, le=100)),         # Hz, env steps per second
    "duration": (float, Bounds(gt=0, le=3600)),              # s
    "other_vehicles_type": (str, Bounds()),                  # import path of a highway_env Vehicle subclass
    "screen_width": (int, Bounds(ge=1, le=4096)), "screen_height": (int, Bounds(ge=1, le=4096)),  # px
    "centering_position": (tuple[float, float], Bounds()),   # fractions of the screen
    "scaling": (float, Bounds(gt=0, le=1000)),               # px per m
    "show_trajectories": _BOOL, "render_agent": _BOOL, "offscreen_rendering": (bool | None, Bounds()),
    "manual_control": _BOOL, "real_time_rendering": _BOOL, "neighbour_vehicles_connected_lanes": _BOOL,
    "lanes_count": (int, Bounds(ge=1, le=10)),
    "vehicles_count": (int, Bounds(ge=0, le=100)),
    "controlled_vehicles": (int, Bounds(ge=1, le=1)),        # the adapter drives one ego
    "initial_lane_id": (int | None, Bounds(ge=0)),           # below lanes_count; None: drawn
    "ego_spacing": (float, Bounds(gt=0, le=100)), "vehicles_density": (float, Bounds(gt=0, le=100)),
    "collision_reward": _FLOAT, "right_lane_reward": _FLOAT, "high_speed_reward": _FLOAT,
    "lane_change_reward": _FLOAT, "arrived_reward": _FLOAT,
    "reward_speed_range": (tuple[float, float], Bounds()),   # m/s, increasing
    "normalize_reward": _BOOL, "offroad_terminal": _BOOL,
    "destination": (str | None, Bounds(choices=("o1", "o2", "o3"))),  # intersection exit; None: none (any exit)
    "initial_vehicle_count": (int, Bounds(ge=0, le=100)),
    "spawn_probability": (float, Bounds(ge=0, le=1)),
}
# Class attributes of the other drivers' class that intersection-v2's reset overwrites (process-wide); the
# adapter gives every env its own values before each reset and step, so that a seed gives the same episode
# whatever other highway env ran before in the process.
DRIVER_CONSTANTS = ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN")
_pristine_drivers: dict[type, dict[str, Any]] = {}  # driver class -> its constants when the adapter first saw it


def _pristine(drivers: type) -> dict[str, Any]:
    """The drivers' ``DRIVER_CONSTANTS`` as this process' adapter first saw them."""
    return dict(_pristine_drivers.setdefault(
        drivers, {k: getattr(drivers, k) for k in DRIVER_CONSTANTS if hasattr(drivers, k)}))


class HighwayAdapterEnv(CagefreeEnv):
    """Base of the adapter ids; a subclass names its highway-env id and its defaults."""

    highway_id: str = ""
    defaults: dict[str, Any] = {}        # HighwayParams defaults of this id
    destinations: tuple[str, ...] = ()   # exits the episode's destination is drawn from (intersection)
    normalized_range: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())  # keys summed at the ends of the
    # reward range highway-env's normalize_reward maps to [0, 1]
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 5}
    config_name = "highway"
    episode_metrics = {"crashed": ("crashed", "any"), "mean_speed": ("speed", "mean"),
                       "cost": ("stage_cost", "sum")}  # the row keeps its name: our cost summed over the episode

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        import highway_env  # noqa: F401  (registers highway-env's ids)

        config = dict(config or {})
        fields = {f.name for f in dataclasses.fields(hw.HighwayParams)}
        # a highway-env action/observation dict stays a highway-env key (refused below); a string is our option
        ours = {k: config.pop(k) for k in list(config)
                if k in fields and not (k in hw.ADAPTER_SET_KEYS and isinstance(config[k], dict))}
        self._setup(hw.HighwayParams(**self.defaults), ours, render_mode)
        config = self._check_highway_config(config)
        if "road_edges" not in ours:  # the road's edges where the id's road is straight (highway-fast)
            edges = self._road_edges({**self._highway_class().default_config(), **config})
            if edges is not None:
                self.params = dataclasses.replace(self.params, road_edges=edges,
                                                  road_heading=0.0 if "road_heading" not in ours else self.params.road_heading)
        p = self.params
        self._fixed_destination = "destination" in config
        absolute = {"type": "Kinematics", "vehicles_count": p.vehicles, "features": list(hw.FEATURES),
                    "absolute": True, "normalize": False, "clip": False, "see_behind": True, "order": "sorted"}
        observation = absolute
        if p.observation == "relative":  # highway-env observes both at once (intersection-v2 spawns after)
            relative = {**self._highway_class().default_config()["observation"], "vehicles_count": p.vehicles,
                        "absolute": False, "normalize": True, "clip": True}
            observation = {"type": "TupleObservation", "observation_configs": [relative, absolute]}
        action = {"type": "ContinuousAction" if p.action == "continuous" else "DiscreteMetaAction"}
        self.highway = gym.make(self.highway_id, config={**config, "action": action, "observation": observation},
                                render_mode=render_mode)
        self._highway_config = json.loads(json.dumps(
            {k: v for k, v in self.highway.unwrapped.config.items() if k != "destination" or self._fixed_destination},
            default=repr))
        self.ego_params = hw.EgoParams.from_highway_config(self.highway.unwrapped.config)
        self._model = hw.HighwayModel(self.ego_params, p)
        self._info_params = dataclasses.replace(p, collision_sweep=False)  # info's stage_cost: at the knot
        if p.action == "continuous":
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        else:
            self.action_space = spaces.Discrete(int(self.highway.action_space.n))
        duration = float(self.highway.unwrapped.config["duration"])
        self._episode_steps = min(p.max_steps, math.ceil(duration * self.ego_params.policy_frequency - 1e-9))
        if p.observation == "relative":
            self.observation_space = spaces.Box(-1.0, 1.0, (int(np.prod(self.highway.observation_space[0].shape)),),
                                                np.float32)
        else:
            low = np.full(p.observation_dim, -np.inf, np.float32)
            high = np.full(p.observation_dim, np.inf, np.float32)
            low[-1], high[-1] = 0.0, self._episode_steps * self.dt
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._drivers = self._driver_class()
        self._driver_constants = _pristine(self._drivers)

    @property
    def model(self) -> hw.HighwayModel:
        """The planners' model; ValueError unless the env has the absolute observation and continuous actions
        the model reads and drives."""
        p = self.params
        if p.observation != "absolute" or p.action != "continuous":
            raise ValueError(f"the planners' HighwayModel reads the absolute observation and drives continuous "
                             f"actions, but this env was made with config observation={p.observation!r}, "
                             f"action={p.action!r}; make it with observation='absolute', action='continuous' "
                             f"(the defaults) to use a planner")
        return self._model

    def _check_highway_config(self, config: dict[str, Any]) -> dict[str, Any]:
        """The user's highway-env keys, checked by ``HIGHWAY_KEYS`` and the rules between keys (on the config
        merged with highway-env's defaults); ValueError naming the key, the value and what is allowed."""
        defaults = self._highway_class().default_config()
        forced = hw.ADAPTER_SET_KEYS & set(config)
        if forced:
            raise ValueError(f"the adapter sets highway-env's {sorted(forced)} itself; use the adapter's options "
                             f"observation= one of {list(hw.OBSERVATIONS)} and action= one of {list(hw.ACTIONS)} "
                             f"(strings) instead")
        allowed = set(defaults) - hw.ADAPTER_SET_KEYS
        unknown = set(config) - allowed
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}: the adapter takes "
                             f"{sorted(f.name for f in dataclasses.fields(hw.HighwayParams))} and highway-env's "
                             f"{self.highway_id} takes {sorted(allowed & set(HIGHWAY_KEYS))}")
        unchecked = set(config) - set(HIGHWAY_KEYS)
        if unchecked:
            raise ValueError(f"highway-env's {sorted(unchecked)} (highway-env "
                             f"{importlib.metadata.version('highway-env')}) are not validated by the adapter, which "
                             f"therefore does not pass them on; it takes {sorted(allowed & set(HIGHWAY_KEYS))}")
        checked = {}
        for key, value in config.items():
            tp, bounds = HIGHWAY_KEYS[key]
            v = coerce(value, tp, f"config[{key!r}]", bounds)
            checked[key] = value if tp is float and type(value) is int else v  # 30 stays 30 (the cache key)
        c = {**defaults, **checked}
        if c["simulation_frequency"] % c["policy_frequency"]:
            raise ValueError(f"config['simulation_frequency']={c['simulation_frequency']} is invalid: expected a "
                             f"multiple of config['policy_frequency']={c['policy_frequency']}")
        lo, hi = c["reward_speed_range"]
        if not lo < hi:
            raise ValueError(f"config['reward_speed_range']={c['reward_speed_range']!r} is invalid: expected "
                             f"increasing speeds (low < high), m/s")
        if c.get("initial_lane_id") is not None and c["initial_lane_id"] >= c["lanes_count"]:
            raise ValueError(f"config['initial_lane_id']={c['initial_lane_id']} is invalid: expected a lane "
                             f"below lanes_count={c['lanes_count']}, or None")
        ends = [sum(float(c[k]) for k in keys) for keys in self.normalized_range]
        if c["normalize_reward"] and ends[0] == ends[1]:
            raise ValueError(f"normalize_reward maps the rewards {' + '.join(self.normalized_range[0])} = {ends[0]} "
                             f"and {' + '.join(self.normalized_range[1])} = {ends[1]} to 0 and 1: they must differ")
        self._driver_class(c["other_vehicles_type"])
        return checked

    def _road_edges(self, config: dict[str, Any]) -> tuple[float, float] | None:
        """(low, high) y of the road's edges for ``HighwayParams.road_edges`` where the id's road is straight
        along x (None here: no road term)."""
        return None

    def _driver_class(self, path: str | None = None) -> type:
        """The class ``other_vehicles_type`` names (default: this env's); ValueError unless it is a highway-env
        ``Vehicle`` subclass."""
        from highway_env import utils
        from highway_env.vehicle.kinematics import Vehicle

        path = self.highway.unwrapped.config["other_vehicles_type"] if path is None else path
        try:
            cls = utils.class_from_path(path)
        except (ImportError, AttributeError, ValueError):
            cls = None
        if not (isinstance(cls, type) and issubclass(cls, Vehicle)):
            raise ValueError(f"config['other_vehicles_type']={path!r} is invalid: expected the import path of a "
                             f"highway_env.vehicle.kinematics.Vehicle subclass, e.g. "
                             f"'highway_env.vehicle.behavior.IDMVehicle'")
        return cls

    def _set_drivers(self) -> None:
        """Give the drivers' class this env's ``DRIVER_CONSTANTS`` (see there)."""
        for key, value in self._driver_constants.items():
            setattr(self._drivers, key, value)

    def _highway_class(self):
        from gymnasium.envs.registration import load_env_creator

        return load_env_creator(gym.spec(self.highway_id).entry_point)

    @property
    def external_params(self) -> dict[str, Any]:
        """highway-env's version and resolved config (what changes a result beyond ``params``; the benchmark's
        cache key includes it). The destination is left out unless the user fixed it: the adapter draws it per episode."""
        return {"highway_env": self._highway_config, "highway_env_version": importlib.metadata.version("highway-env")}

    @property
    def dt(self) -> float:
        """Seconds per env step (1 / policy_frequency)."""
        return self.ego_params.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        highway_seed = int(self.np_random.integers(2**31 - 1))
        if self.destinations and not self._fixed_destination:
            self.highway.unwrapped.config["destination"] = str(self.np_random.choice(self.destinations))
        self._driver_constants = _pristine(self._drivers)
        self._set_drivers()
        kinematics, info = self.highway.reset(seed=highway_seed, options=options)
        self._driver_constants = {k: getattr(self._drivers, k) for k in self._driver_constants}  # as reset set them
        self._steps = 0
        self._plan_route()
        self._begin_episode()
        obs, absolute = self._obs(kinematics)
        # highway-env's reset info reports an (unseeded) random action sample; no action was taken: zeros (IDLE)
        none = (np.zeros(2, np.float32) if self.params.action == "continuous"
                else self.highway.unwrapped.action_type.actions_indexes["IDLE"])
        return obs, self._info({**info, "action": none}, absolute, np.zeros(2))

    def step(self, action):
        self._check_step()
        u = check_action(action, self.action_space)
        self._set_drivers()
        kinematics, reward, terminated, truncated, info = self.highway.step(
            u.astype(np.float32) if self.params.action == "continuous" else u)
        self._steps += 1
        truncated = truncated or self._steps >= self._episode_steps
        obs, absolute = self._obs(kinematics)
        info = self._info(info, absolute, u if self.params.action == "continuous" else self._controller_action())
        if terminated or truncated:
            self._end_episode()
            info["is_success"] = bool(not info["crashed"] and self._arrived())
        return obs, float(reward), bool(terminated), bool(truncated), info

    def _arrived(self) -> bool:
        """highway-env's ``has_arrived`` (where it has one), at the episode's destination (where it has one):
        intersection-v2 ends an episode when the ego reaches any exit, a U-turn included."""
        env = self.highway.unwrapped
        has_arrived = getattr(env, "has_arrived", None)
        if has_arrived is None:
            return True
        destination = env.config.get("destination")
        return bool(has_arrived(env.vehicle)) and (not destination or env.vehicle.lane_index[1] == destination)

    def _obs(self, kinematics) -> tuple[np.ndarray, np.ndarray]:
        """highway-env's observation -> (the observation of this env's ``observation`` option, the absolute one)."""
        if self.params.observation == "relative":
            relative, absolute = kinematics
            return np.asarray(relative, np.float32).ravel(), self._absolute_obs(absolute)
        obs = self._absolute_obs(kinematics)
        return obs, obs

    def _absolute_obs(self, kinematics) -> np.ndarray:
        """The absolute observation (module docstring) from absolute Kinematics rows."""
        return np.concatenate([np.asarray(kinematics, np.float64).ravel(), self._route_points().ravel(),
                               [self._steps * self.dt]]).astype(np.float32)

    def _controller_action(self) -> np.ndarray:
        """The ego controller's last (acceleration, steering) as a ContinuousAction in [-1, 1]² (what
        ``stage_cost`` weighs under ``action="discrete_meta"``)."""
        applied = self.highway.unwrapped.vehicle.action
        (a_lo, a_hi), (s_lo, s_hi) = self.ego_params.acceleration_range, self.ego_params.steering_range
        return np.clip([2 * (applied["acceleration"] - a_lo) / (a_hi - a_lo) - 1,
                        2 * (applied["steering"] - s_lo) / (s_hi - s_lo) - 1], -1.0, 1.0)

    def _info(self, info: dict, absolute: np.ndarray, u: np.ndarray) -> dict:
        """highway-env's info plus ours, from the absolute observation ``absolute`` whatever the ``observation``."""
        x, _ = self._model.split_observation(absolute)
        return {**info, "state": x, "cost": float(bool(info["crashed"])),
                "stage_cost": float(hw.stage_cost(x.astype(np.float64), u, self.ego_params, self._info_params, np))}

    def _plan_route(self) -> None:
        """Fix the episode's route at reset: the ego's lane, then (where the env has a destination) the lanes
        of highway-env's shortest path to it. Without a destination the route is re-read each step as the
        ego's current lane (a motorway: changing lanes is the planner's choice)."""
        env = self.highway.unwrapped
        network, start = env.road.network, env.vehicle.lane_index
        destination = env.config.get("destination")
        self._route_lanes, self._route_index = None, 0
        if destination:
            path = network.shortest_path(start[1], destination) or []
            self._route_lanes = [network.get_lane(start)] + [network.get_lane((a, b, 0))
                                                              for a, b in zip(path[:-1], path[1:])]

    def _route_points(self) -> np.ndarray:
        """K points (K, 2) every ``reference_spacing`` m along the route, from one spacing behind the ego's
        projection on it; past the route's end they go straight on along its last lane."""
        vehicle = self.highway.unwrapped.vehicle
        if self._route_lanes is None:
            lanes, index = [self.highway.unwrapped.road.network.get_lane(vehicle.lane_index)], 0
        else:  # advance along the fixed route once the ego passes a lane's end (never backwards)
            lanes = self._route_lanes
            while (self._route_index + 1 < len(lanes)
                   and lanes[self._route_index].local_coordinates(vehicle.position)[0] > lanes[self._route_index].length):
                self._route_index += 1
            index = self._route_index
        lane = lanes[index]
        s = lane.local_coordinates(vehicle.position)[0] - self.params.reference_spacing
        points = []
        for _ in range(self.params.reference_points):
            while index + 1 < len(lanes) and s > lane.length:  # bounded by the route's length
                s -= lane.length
                index += 1
                lane = lanes[index]
            points.append(lane.position(s, 0.0))
            s += self.params.reference_spacing
        return np.asarray(points, np.float64)

    def render(self):
        """highway-env's own frame (``rgb_array``: (H, W, 3) uint8)."""
        if self._status == "new":
            raise RuntimeError("call reset() before render()")
        return self.highway.render()

    def close(self):
        self.highway.close()
        super().close()


class HighwayFastEnv(HighwayAdapterEnv):
    """``highway-fast-v0``: a 4-lane motorway, 30 s at 1 Hz; the route is the ego's lane."""

    highway_id = "highway-fast-v0"
    # target speed above the others' 21-24 m/s and a collision weight that makes squeezing past a slower car
    # dearer than following it (100: the planners accepted a clipped overtake, 9/50 crashes), the ego's velocity
    # across the road priced (a knot reached at a steep heading swerved across lanes between knots)
    defaults = {"target_speed": 30.0, "speed_weight": 2.0, "collision_weight": 2000.0, "lateral_weight": 1.0,
                "reference_spacing": 10.0, "others_target_speed": 21.0}
    normalized_range = (("collision_reward",), ("high_speed_reward", "right_lane_reward"))

    def _road_edges(self, config: dict[str, Any]) -> tuple[float, float]:
        """highway-env's straight road: lanes_count lanes of StraightLane.DEFAULT_WIDTH (4 m) from y = 0."""
        from highway_env.road.lane import StraightLane

        width = StraightLane.DEFAULT_WIDTH
        return (-width / 2, width * (int(config["lanes_count"]) - 0.5))


class HighwayIntersectionEnv(HighwayAdapterEnv):
    """``intersection-v2``: an unsignalised crossing, 13 s at 1 Hz; the destination exit is drawn from the
    reset seed (or fixed with highway-env's ``destination`` key)."""

    highway_id = "intersection-v2"
    defaults = {"target_speed": 9.0, "others_target_speed": 8.0,  # intersection-v2 spawns its drivers at ~8 m/s
                "idm_distance_wanted": 7.0, "idm_comfort_acc_max": 6.0, "idm_comfort_acc_min": -3.0}  # its reset's
    # IDMVehicle constants
    destinations = ("o1", "o2", "o3")
    normalized_range = (("collision_reward",), ("arrived_reward",))


class HighwayEnvDriver(BaseAgent):
    """highway-env's own driver as a reference agent (registry name ``highway_idm``): an ``IDMVehicle`` (IDM
    longitudinally, MOBIL lane changes, highway-env's steering controller; its target speed the adapter's
    ``target_speed``, its route the episode's destination) computes the ego's (acceleration, steering) from the
    simulator's own state, which the adapter passes on as a ``ContinuousAction``. It reads the simulator (the
    true scene, the road network), unlike the planners: it is the simulator's driver, not a planner. Its
    controller is designed to act every simulation frame, so run it with ``policy_frequency`` equal to
    ``simulation_frequency`` (a held 1-s steering command overshoots the lane); ValueError otherwise."""

    def __init__(self, env: gym.Env):
        adapter = env.unwrapped
        if not isinstance(adapter, HighwayAdapterEnv) or adapter.params.action != "continuous":
            raise ValueError(f"highway_idm drives a cagefree highway adapter env with continuous actions, got "
                             f"{type(adapter).__name__}")
        config = adapter.highway.unwrapped.config
        if config["policy_frequency"] != config["simulation_frequency"]:
            raise ValueError(f"highway_idm acts every simulation frame: make the env with config "
                             f"policy_frequency={config['simulation_frequency']} (= simulation_frequency), got "
                             f"policy_frequency={config['policy_frequency']}")
        super().__init__(None, env.action_space, env.observation_space)
        self.adapter, self._driver = adapter, None

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self._driver = None

    def _act(self, observation, info) -> tuple[np.ndarray, dict[str, float]]:
        from highway_env.vehicle.behavior import IDMVehicle

        sim = self.adapter.highway.unwrapped
        ego, road = sim.vehicle, sim.road
        if self._driver is None or self._driver.road is not road:
            self._driver = IDMVehicle(road, ego.position.copy(), ego.heading, ego.speed,
                                      target_lane_index=ego.lane_index, target_speed=self.adapter.params.target_speed)
            destination = sim.config.get("destination")
            if destination:
                self._driver.plan_route_to(destination)
        driver = self._driver
        driver.position, driver.heading, driver.speed = ego.position.copy(), ego.heading, ego.speed
        driver.lane_index, driver.lane = ego.lane_index, ego.lane
        vehicles = road.vehicles
        road.vehicles = [driver if v is ego else v for v in vehicles]  # it sees the others, not the ego's twin
        try:
            driver.act()
        finally:
            road.vehicles = vehicles
        p = self.adapter.ego_params
        (a_lo, a_hi), (s_lo, s_hi) = p.acceleration_range, p.steering_range
        a, s = driver.action["acceleration"], driver.action["steering"]
        return np.clip([2 * (a - a_lo) / (a_hi - a_lo) - 1, 2 * (s - s_lo) / (s_hi - s_lo) - 1], -1.0, 1.0), \
            {"acceleration": float(a), "steering": float(s)}


def idm_driver(env: gym.Env) -> HighwayEnvDriver:
    """``agents.make("highway_idm", env)``: highway-env's own IDM/MOBIL driver on a highway adapter env."""
    return HighwayEnvDriver(env)
