"""highway-env scenes as envs our trajectory planners drive: ``cagefree/HighwayFast-v0`` (``highway-fast-v0``)
and ``cagefree/HighwayIntersection-v0`` (``intersection-v2``).

The adapter configures highway-env through highway-env's own config: continuous (throttle, steering) actions
in [-1, 1]² and an absolute, unnormalised ``Kinematics`` observation of the ``vehicles`` nearest vehicles
(the ego first). ``gym.make(id, config={...})`` passes highway-env's keys to highway-env and the keys of
``cagefree.models.highway.HighwayParams`` to the adapter; anything else raises ``ValueError`` (as do
``action`` and ``observation``, which the adapter sets). highway-env itself is not copied: its envs, roads and
IDM/MOBIL drivers run unchanged.

Observation ((7 × vehicles) + 2K + 1,) float32: the Kinematics rows (presence, x, y, vx, vy, cos h, sin h),
then K = ``reference_points`` points of the ego's route ahead (m, every ``reference_spacing`` m along its
lane and, in the intersection, the lanes to its destination), then time (s). Reward, termination and
truncation are highway-env's own; ``info`` adds ``cost`` (our stage cost, the planners' objective), ``state``
(the planners' state) and ``is_success`` at the end (not crashed, and arrived where highway-env defines it).
The planners' model is ``env.unwrapped.model`` (``cagefree.models.highway.HighwayModel``).
"""
from __future__ import annotations

import dataclasses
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
        forced = {"action", "observation"} & set(config)
        if forced:
            raise ValueError(f"the adapter sets highway-env's {sorted(forced)} itself (continuous actions, absolute "
                             f"Kinematics); configure the adapter's keys instead")
        unknown = set(config) - allowed
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}: the adapter takes "
                             f"{sorted(f.name for f in dataclasses.fields(hw.HighwayParams))} and highway-env's "
                             f"{self.highway_id} takes {sorted(allowed - {'action', 'observation'})}")
        self._fixed_destination = "destination" in config
        highway_config = {**config, "action": {"type": "ContinuousAction"},
                          "observation": {"type": "Kinematics", "vehicles_count": p.vehicles,
                                          "features": list(hw.FEATURES), "absolute": True, "normalize": False,
                                          "clip": False, "see_behind": True, "order": "sorted"}}
        self.highway = gym.make(self.highway_id, config=highway_config, render_mode=render_mode)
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
    def dt(self) -> float:
        """Seconds per env step (1 / policy_frequency)."""
        return self.ego_params.dt

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        highway_seed = int(self.np_random.integers(2**31 - 1))
        if self.destinations and not self._fixed_destination:
            self.highway.unwrapped.config["destination"] = str(self.np_random.choice(self.destinations))
        kinematics, info = self.highway.reset(seed=highway_seed, options=options)
        self._time, self._steps = 0.0, 0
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
        has_arrived = getattr(self.highway.unwrapped, "has_arrived", None)
        return bool(has_arrived(self.highway.unwrapped.vehicle)) if has_arrived is not None else True

    def _obs(self, kinematics) -> np.ndarray:
        return np.concatenate([np.asarray(kinematics, np.float64).ravel(), self._route_points().ravel(),
                               [self._time]]).astype(np.float32)

    def _info(self, info: dict, obs: np.ndarray, u: np.ndarray) -> dict:
        x, _ = self.model.split_observation(obs)
        return {**info, "state": x, "cost": float(hw.stage_cost(x.astype(np.float64), u, self.params, np))}

    def _route_points(self) -> np.ndarray:
        """K points (K, 2) every ``reference_spacing`` m ahead of the ego along its lane, then along the
        lanes to the episode's destination (where the env has one), then straight on."""
        env = self.highway.unwrapped
        vehicle, network = env.vehicle, env.road.network
        lanes = [vehicle.lane_index]
        destination = env.config.get("destination")
        if destination:
            path = network.shortest_path(vehicle.lane_index[1], destination) or []
            lanes += [(a, b, 0) for a, b in zip(path[:-1], path[1:])]
        lane = network.get_lane(lanes[0])
        s = lane.local_coordinates(vehicle.position)[0]
        points, index = [], 0
        for k in range(1, self.params.reference_points + 1):
            s += self.params.reference_spacing
            while index + 1 < len(lanes) and s > lane.length:  # bounded by the route's length
                s -= lane.length
                index += 1
                lane = network.get_lane(lanes[index])
            points.append(lane.position(s, 0.0))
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
    defaults = {"target_speed": 25.0}


class HighwayIntersectionEnv(HighwayAdapterEnv):
    """``intersection-v2``: an unsignalised crossing, 13 s at 1 Hz; the destination exit is drawn from the
    reset seed (or fixed with highway-env's ``destination`` key)."""

    highway_id = "intersection-v2"
    defaults = {"target_speed": 9.0}
    destinations = ("o1", "o2", "o3")
