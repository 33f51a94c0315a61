"""cagefree: Gymnasium environments and JAX planners from H. Nishimura's thesis (Stanford, 2021).

Importing the package registers every ``cagefree/…`` env id (idempotently). A scenario adds its lines to
``ENV_IDS`` and, for a belief-MDP id, to ``BELIEF_IDS``.

The ids are registered with ``disable_env_checker=True``: gymnasium's ``PassiveEnvChecker`` (gymnasium 1.x)
marks its first reset as checked before calling it, so a first ``reset`` that raises (a bad seed) left every
later ``step`` failing with ``TypeError: cannot unpack non-iterable NoneType``. Every id passes gymnasium's
full ``check_env`` in the test suite instead.
"""
from __future__ import annotations

import gymnasium as gym

__version__ = "0.10.0"
__all__ = ["ENV_IDS", "BELIEF_IDS", "FUNCTIONAL_IDS", "SCENARIO_AGENTS", "__version__"]

# agents that belong to one scenario: name -> (entry point, summary); ``cagefree.agents`` registers them,
# importing nothing yet
SCENARIO_AGENTS: dict[str, tuple[str, str]] = {
    "highway_idm": ("cagefree.envs.highway:idm_driver",
                    "highway adapter envs: highway-env's own IDM/MOBIL driver (reads the simulator: a reference)"),
}

ENV_IDS: dict[str, str] = {
    "cagefree/PedestrianCrossing-v0": "cagefree.envs.pedestrian_crossing:PedestrianCrossingEnv",
    "cagefree/RangeOnlyTracking-v0": "cagefree.envs.target_tracking:RangeOnlyTrackingEnv",
    "cagefree/ObjectManipulation-v0": "cagefree.envs.manipulation:ObjectManipulationEnv",
    "cagefree/CrowdNavigation-v0": "cagefree.envs.crowd_navigation:CrowdNavigationEnv",
    "cagefree/CrowdIntersection-v0": "cagefree.envs.crowd_navigation:CrowdIntersectionEnv",
    "cagefree/MotionCommunication-v0": "cagefree.envs.motion_communication:MotionCommunicationEnv",
    "cagefree/HighwayFast-v0": "cagefree.envs.highway:HighwayFastEnv",
    "cagefree/HighwayIntersection-v0": "cagefree.envs.highway:HighwayIntersectionEnv",
}
BELIEF_IDS: dict[str, tuple[str, str]] = {  # belief-MDP id -> (the POMDP id it wraps, its filter factory)
    "cagefree/RangeOnlyTrackingBelief-v0": ("cagefree/RangeOnlyTracking-v0",
                                            "cagefree.models.target_tracking:make_filter"),
    "cagefree/ObjectManipulationBelief-v0": ("cagefree/ObjectManipulation-v0",
                                             "cagefree.models.manipulation:make_filter"),
    "cagefree/MotionCommunicationBelief-v0": ("cagefree/MotionCommunication-v0",
                                              "cagefree.models.motion_communication:make_filter"),
}

FUNCTIONAL_IDS: dict[str, str] = {  # POMDP id -> its JAX functional env (``cagefree.functional``); the belief
    # ids over these get one too, composed with their filter
    "cagefree/PedestrianCrossing-v0": "cagefree.functional.pedestrian_crossing:PedestrianCrossing",
    "cagefree/RangeOnlyTracking-v0": "cagefree.functional.target_tracking:RangeOnlyTracking",
    "cagefree/ObjectManipulation-v0": "cagefree.functional.manipulation:ObjectManipulation",
    "cagefree/CrowdNavigation-v0": "cagefree.functional.crowd_navigation:CrowdNavigation",
    "cagefree/CrowdIntersection-v0": "cagefree.functional.crowd_navigation:CrowdIntersection",
    "cagefree/MotionCommunication-v0": "cagefree.functional.motion_communication:MotionCommunication",
}


class VectorEntryPoint:
    """``vector_entry_point`` of an id with a functional env: ``gym.make_vec(id, num_envs,
    vectorization_mode="vector_entry_point", config=...)`` builds a ``cagefree.functional.FunctionalVectorEnv``
    (imported only then: gymnax and flax load on first use)."""

    def __init__(self, env_id: str):
        self.env_id = env_id

    def __call__(self, num_envs: int = 1, config=None, render_mode=None, max_episode_steps=None, max_resets="auto",
                 **kwargs):
        from cagefree.functional.vector import FunctionalVectorEnv

        kwargs.pop("pomdp_id", None), kwargs.pop("filter", None)  # the belief ids' registration kwargs
        if kwargs:
            raise ValueError(f"unknown argument(s) {sorted(kwargs)} for the functional vector env of {self.env_id}; "
                             "it takes num_envs, config and max_resets")
        return FunctionalVectorEnv(self.env_id, num_envs, config, render_mode, max_episode_steps, max_resets)

    def __repr__(self) -> str:
        return f"VectorEntryPoint({self.env_id!r})"


def _register() -> None:
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            vector = VectorEntryPoint(env_id) if env_id in FUNCTIONAL_IDS else None
            gym.register(id=env_id, entry_point=entry_point, vector_entry_point=vector, disable_env_checker=True)
    for env_id, (base, filter_factory) in BELIEF_IDS.items():
        if env_id not in gym.registry:  # a factory rather than additional_wrappers: make_vec's vector_entry_point
            # mode refuses specs with additional wrappers
            vector = VectorEntryPoint(env_id) if base in FUNCTIONAL_IDS else None
            gym.register(id=env_id, entry_point="cagefree.wrappers.belief:make_belief_env",
                         vector_entry_point=vector, kwargs={"pomdp_id": base, "filter": filter_factory},
                         disable_env_checker=True)


_register()
