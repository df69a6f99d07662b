"""Monte-Carlo trajectories from the per-step bivariate Gaussians (as the reference samples).

Every future step and pedestrian is drawn independently (no temporal or joint correlation),
then the displacements are accumulated from the last observed position.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .model import gaussian_params


def sample_displacements(key, out, k: int):
    """``out [B, T, N, 5]`` -> ``k`` displacement samples ``[k, B, T, N, 2]`` (reparameterised)."""
    mu, sigma, rho = gaussian_params(out)
    z = jax.random.normal(key, (k,) + mu.shape, mu.dtype)
    dx = sigma[..., 0] * z[..., 0]
    dy = sigma[..., 1] * (rho * z[..., 0] + jnp.sqrt(jnp.maximum(1.0 - rho * rho, 0.0)) * z[..., 1])
    return mu + jnp.stack([dx, dy], axis=-1)


def to_absolute(rel, last_pos):
    """Displacements ``[..., T, N, 2]`` + last observed position ``[..., N, 2]`` -> positions."""
    return last_pos[..., None, :, :] + jnp.cumsum(rel, axis=-3)


def sample_trajectories(key, out, last_pos, k: int):
    """``k`` absolute trajectories ``[k, B, T, N, 2]``."""
    return to_absolute(sample_displacements(key, out, k), last_pos)


def mean_trajectory(out, last_pos):
    """The mean-displacement trajectory ``[B, T, N, 2]`` (the K = 1 protocol)."""
    return to_absolute(out[..., 0:2], last_pos)
