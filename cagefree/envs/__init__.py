"""Gymnasium environments: thin shells over ``cagefree.models``, one module per scenario."""
from cagefree.envs.manipulation import ObjectManipulationEnv
from cagefree.envs.pedestrian_crossing import PedestrianCrossingEnv
from cagefree.envs.target_tracking import RangeOnlyTrackingEnv

__all__ = ["ObjectManipulationEnv", "PedestrianCrossingEnv", "RangeOnlyTrackingEnv"]
