"""Monte-Carlo trajectories from the per-step bivariate Gaussians (as the reference samples).

Every future step and pedestrian is drawn independently (no temporal or joint correlation),
then the displacements are accumulated from the last observed position.

Evaluation draws its noise per pedestrian (``pedestrian_noise``): pedestrian ``j`` of window
``w`` always gets ``normal(fold_in(fold_in(key, w), j))``, so a test number depends on the
sampling seed only, never on how windows were padded or batched (buckets, batch sizes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .model import gaussian_params


def pedestrian_noise(key, ids, n: int, k: int, steps: int):
    """Standard normals ``[k, B, steps, n, 2]`` for windows ``ids [B]`` (global window
    indices), one independent stream per (window, pedestrian slot)."""

    def one(w, j):
        return jax.random.normal(jax.random.fold_in(jax.random.fold_in(key, w), j),
                                 (k, steps, 2))

    z = jax.vmap(lambda w: jax.vmap(lambda j: one(w, j))(jnp.arange(n)))(ids)  # [B, n, k, T, 2]
    return z.transpose(2, 0, 3, 1, 4)


def sample_displacements(key, out, k: int, noise=None):
    """``out [B, T, N, 5]`` -> ``k`` displacement samples ``[k, B, T, N, 2]`` (reparameterised).

    ``noise [k, B, T, N, 2]``: the standard normals to use (else drawn from ``key``)."""
    mu, sigma, rho = gaussian_params(out)
    z = jax.random.normal(key, (k,) + mu.shape, mu.dtype) if noise is None else noise
    dx = sigma[..., 0] * z[..., 0]
    dy = sigma[..., 1] * (rho * z[..., 0] + jnp.sqrt(jnp.maximum(1.0 - rho * rho, 0.0)) * z[..., 1])
    return mu + jnp.stack([dx, dy], axis=-1)


def to_absolute(rel, last_pos):
    """Displacements ``[..., T, N, 2]`` + last observed position ``[..., N, 2]`` -> positions."""
    return last_pos[..., None, :, :] + jnp.cumsum(rel, axis=-3)


def sample_trajectories(key, out, last_pos, k: int, ids=None):
    """``k`` absolute trajectories ``[k, B, T, N, 2]``; with ``ids [B]`` (window indices) the
    noise is ``pedestrian_noise`` (independent of batching)."""
    noise = None
    if ids is not None:
        B, T, N, _ = out.shape
        noise = pedestrian_noise(key, ids, N, k, T)
    return to_absolute(sample_displacements(key, out, k, noise), last_pos)


def mean_trajectory(out, last_pos):
    """The mean-displacement trajectory ``[B, T, N, 2]`` (the K = 1 protocol)."""
    return to_absolute(out[..., 0:2], last_pos)
