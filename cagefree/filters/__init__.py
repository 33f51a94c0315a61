"""Bayesian filters as pure JAX functions over an explicit Gaussian belief pytree.

``predict(belief, u, ...) -> belief`` and ``update(belief, y, ...) -> belief`` for the Kalman filter (linear
models), the extended Kalman filter (also continuous-discrete: ``cd_ekf_predict``/``cd_ekf_update``) and the
unscented Kalman filter; ``flatten``/``unflatten`` map a belief to a fixed-length vector (mean, then the upper
triangle of the covariance) for Gymnasium observations.
Covariances are kept symmetric positive definite (Joseph-form updates, symmetrisation, a jitter floor).
"""
from cagefree.filters.cdekf import cd_ekf_predict, cd_ekf_sample_update, cd_ekf_update
from cagefree.filters.gaussian import GaussianBelief, flatten, flat_size, unflatten
from cagefree.filters.kalman import ekf_predict, ekf_update, kf_predict, kf_update
from cagefree.filters.ukf import UKFParams, ukf_predict, ukf_update, ukf_update_augmented

__all__ = ["GaussianBelief", "flatten", "unflatten", "flat_size", "kf_predict", "kf_update", "ekf_predict",
           "ekf_update", "UKFParams", "ukf_predict", "ukf_update", "ukf_update_augmented",
           "cd_ekf_predict", "cd_ekf_update", "cd_ekf_sample_update"]
