"""highway-env scenes as envs our trajectory planners drive: ``cagefree/HighwayFast-v0`` (``highway-fast-v0``)
and ``cagefree/HighwayIntersection-v0`` (``intersection-v2``).

The adapter configures highway-env through highway-env's own config: continuous (throttle, steering) actions
in [-1, 1]² and an absolute, unnormalised ``Kinematics`` observation of the ``vehicles`` nearest vehicles
(the ego first). ``gym.make(id, config={...})`` passes highway-env's keys to highway-env and the keys of
``cagefree.models.highway.HighwayParams`` to the adapter; anything else raises ``ValueError`` (as do
``action`` and ``observation``, which the adapter sets). highway-env itself is not copied: its envs, roads and
IDM/MOBIL drivers run unchanged.

Observation ((7 × vehicles) + 2K + 1,) float32: the Kinematics rows (presence, x, y, vx, vy, cos h, sin h),
then K = ``reference_points`` points of the ego's route (m, every ``reference_spacing`` m from one spacing
behind the ego: along its lane and, in the intersection, along the lanes to its destination, fixed at
reset), then time (s). Reward, termination and
truncation are highway-env's own; ``info`` adds ``cost`` (our stage cost, the planners' objective), ``state``
(the planners' state) and ``is_success`` at the end (not crashed, and arrived where highway-env defines it, at
the episode's destination where there is one).
The planners' model is ``env.unwrapped.model`` (``cagefree.models.highway.HighwayModel``).
"""
from __future__ import annotations

import dataclasses
import importlib.metadata
import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cagefree.actions import check_action
from cagefree.config import merge_config
from cagefree.envs._base import CagefreeEnv
from cagefree.models import highway as hw


class HighwayAdapterEnv(CagefreeEnv):
    """Base of the adapter ids; a subclass names its highway-env id and its defaults."""

    highway_id: str = ""
    defaults: dict[str, Any] = {}        # HighwayParams defaults of this id
    destinations: tuple[str, ...] = ()   # exits the episode's destination is drawn from (intersection)
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 5}
    config_name = "highway"
    episode_metrics = {"crashed": ("crashed", "any"), "mean_speed": ("speed", "mean"), "cost": ("cost", "sum")}

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        import highway_env  # noqa: F401  (registers highway-env's ids)

        config = dict(config or {})
        ours = {k: config.pop(k) for k in list(config) if k in {f.name for f in dataclasses.fields(hw.HighwayParams)}}
        self._setup(hw.HighwayParams(**self.defaults), ours, render_mode)
        p = self.params
        allowed = set(self._highway_class().default_config())
        forced = hw.ADAPTER_SET_KEYS & set(config)
        if forced:
            raise ValueError(f"the adapter sets highway-env's {sorted(forced)} itself (continuous actions, absolute "
                             f"Kinematics); configure the adapter's keys instead")
        unknown = set(config) - allowed
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}: the adapter takes "
                             f"{sorted(f.name for f in dataclasses.fields(hw.HighwayParams))} and highway-env's "
                             f"{self.highway_id} takes {sorted(allowed - hw.ADAPTER_SET_KEYS)}")
        self._fixed_destination = "destination" in config
        highway_config = {**config, "action": {"type": "ContinuousAction"},
                          "observation": {"type": "Kinematics", "vehicles_count": p.vehicles,
                                          "features": list(hw.FEATURES), "absolute": True, "normalize": False,
                                          "clip": False, "see_behind": True, "order": "sorted"}}
        self.highway = gym.make(self.highway_id, config=highway_config, render_mode=render_mode)
        self._highway_config = json.loads(json.dumps(
            {k: v for k, v in self.highway.unwrapped.config.items() if k != "destination" or self._fixed_destination},
            default=repr))
        self.ego_params = hw.EgoParams.from_highway_config(self.highway.unwrapped.config)
        self.model = hw.HighwayModel(self.ego_params, p)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        duration = float(self.highway.unwrapped.config.get("duration", 1e6))
        low = np.full(p.observation_dim, -np.inf, np.float32)
        high = np.full(p.observation_dim, np.inf, np.float32)
        low[-1], high[-1] = 0.0, duration
        self.observation_space = spaces.Box(low, high, dtype=np.float32)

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
        kinematics, info = self.highway.reset(seed=highway_seed, options=options)
        self._time, self._steps = 0.0, 0
        self._plan_route()
        self._begin_episode()
        obs = self._obs(kinematics)
        return obs, self._info(info, obs, np.zeros(2))

    def step(self, action):
        self._check_step()
        u = check_action(action, self.action_space)
        kinematics, reward, terminated, truncated, info = self.highway.step(u.astype(np.float32))
        self._time += self.dt
        self._steps += 1
        truncated = truncated or self._steps >= self.params.max_steps
        obs = self._obs(kinematics)
        info = self._info(info, obs, u)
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

    def _obs(self, kinematics) -> np.ndarray:
        return np.concatenate([np.asarray(kinematics, np.float64).ravel(), self._route_points().ravel(),
                               [self._time]]).astype(np.float32)

    def _info(self, info: dict, obs: np.ndarray, u: np.ndarray) -> dict:
        x, _ = self.model.split_observation(obs)
        return {**info, "state": x, "cost": float(hw.stage_cost(x.astype(np.float64), u, self.params, np))}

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
    defaults = {"target_speed": 25.0, "reference_spacing": 10.0}


class HighwayIntersectionEnv(HighwayAdapterEnv):
    """``intersection-v2``: an unsignalised crossing, 13 s at 1 Hz; the destination exit is drawn from the
    reset seed (or fixed with highway-env's ``destination`` key)."""

    highway_id = "intersection-v2"
    defaults = {"target_speed": 9.0}
    destinations = ("o1", "o2", "o3")
