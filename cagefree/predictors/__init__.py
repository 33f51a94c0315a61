"""Trajectory predictors: maps from measured position histories to samples of future positions.

Generic part (no scenario): ``ConstantVelocityPredictor`` (linear-Gaussian, pure JAX, batched), ``GaussianVelocityPredictor``
(a known velocity distribution) and the
best-of-M ``ade_fde`` metric. Data part: ``data`` reads the ETH/UCY text files (Trajectron++ layout) and cuts
them into fixed-length evaluation ``windows``.
"""
from cagefree.predictors.constant_velocity import ConstantVelocityPredictor
from cagefree.predictors.gaussian_velocity import GaussianVelocityPredictor
from cagefree.predictors.data import Track, load_file, load_scene, windows
from cagefree.predictors.metrics import ade_fde

__all__ = ["ConstantVelocityPredictor", "GaussianVelocityPredictor", "ade_fde", "Track", "load_file", "load_scene", "windows"]
