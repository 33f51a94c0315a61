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

__version__ = "0.7.0"
__all__ = ["ENV_IDS", "BELIEF_IDS", "__version__"]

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


def _register() -> None:
    from gymnasium.envs.registration import WrapperSpec

    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, disable_env_checker=True)
    for env_id, (base, filter_factory) in BELIEF_IDS.items():
        if env_id not in gym.registry:
            belief = WrapperSpec("BeliefWrapper", "cagefree.wrappers.belief:BeliefWrapper", {"filter": filter_factory})
            gym.register(id=env_id, entry_point=ENV_IDS[base], additional_wrappers=(belief,),
                         disable_env_checker=True)


_register()
