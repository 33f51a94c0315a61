"""Pure model layer: dynamics, observation, cost, noise and belief filter of each scenario (no Gymnasium).

Functions take an array namespace ``xp`` where the envs step them with NumPy (``jax.numpy`` by default), so
the same definition serves the env, the filters and the jit-compiled planners. One module per scenario.
"""
from cagefree.models.manipulation import ManipulationFilter, ManipulationModel, ManipulationParams
from cagefree.models.pedestrian_crossing import PedestrianCrossingModel, PedestrianCrossingParams
from cagefree.models.target_tracking import TargetTrackingModel, TargetTrackingParams, TrackingFilter

__all__ = ["ManipulationFilter", "ManipulationModel", "ManipulationParams", "PedestrianCrossingModel", "PedestrianCrossingParams", "TargetTrackingModel",
           "TargetTrackingParams", "TrackingFilter"]
