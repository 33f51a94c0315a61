"""Displacement metrics of sampled trajectory predictions (positions in metres)."""
from __future__ import annotations

import jax.numpy as jnp


def ade_fde(samples, futures) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Best-of-M average and final displacement errors, in the units of the positions (m).

    Args:
        samples: (N, M, T, 2) M sampled future trajectories for each of N windows.
        futures: (N, T, 2) the true future positions.

    Returns:
        (ade, fde), scalars: for each window the minimum over the M samples of the mean over T of the Euclidean
        displacement (ADE) and, separately, the minimum of the displacement at the last step (FDE); then the
        mean over the N windows (the Social GAN / Trajectron++ "best-of-M" protocol). M = 1 gives the plain
        ADE/FDE of a deterministic prediction.

    Raises:
        ValueError: the shapes do not fit (N, M, T, 2) and (N, T, 2), or N, M or T is 0.
    """
    samples, futures = jnp.asarray(samples), jnp.asarray(futures)
    if samples.ndim != 4 or samples.shape[-1] != 2:
        raise ValueError(f"samples must have shape (N, M, T, 2), got {samples.shape}")
    n, m, t, _ = samples.shape
    if futures.shape != (n, t, 2):
        raise ValueError(f"futures must have shape (N, T, 2) = {(n, t, 2)} to match samples {samples.shape}, "
                         f"got {futures.shape}")
    if 0 in (n, m, t):
        raise ValueError(f"ade_fde needs N, M, T >= 1, got samples of shape {samples.shape}")
    dist = jnp.linalg.norm(samples - futures[:, None], axis=-1)          # (N, M, T)
    return dist.mean(-1).min(-1).mean(), dist[..., -1].min(-1).mean()
