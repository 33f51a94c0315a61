"""Gymnasium environments: thin shells over ``cagefree.models``."""
from cagefree.envs.pedestrian_crossing import PedestrianCrossingEnv

__all__ = ["PedestrianCrossingEnv"]
