"""Pure model layer: dynamics, observation, cost and noise of each scenario (no Gymnasium import).

Functions take an array namespace ``xp`` (``jax.numpy`` by default, ``numpy`` for the envs' fast
stepping); the same definition therefore serves the env, the filters and the jit-compiled planners.
"""
from cagefree.models.pedestrian_crossing import PedestrianCrossingModel, PedestrianCrossingParams

__all__ = ["PedestrianCrossingModel", "PedestrianCrossingParams"]
