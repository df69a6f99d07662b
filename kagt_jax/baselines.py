"""Deterministic baselines: least-squares linear fit and constant velocity.

Both map ``obs_pos [B, T_obs, N, 2]`` to future positions ``[B, T_pred, N, 2]``.
"""

from __future__ import annotations

import jax.numpy as jnp


def linear(obs_pos, pred_len: int = 12):
    """Least-squares line through the observed positions (per coordinate), extrapolated."""
    T = obs_pos.shape[1]
    t = jnp.arange(T, dtype=obs_pos.dtype)
    tc = t - t.mean()
    mean = obs_pos.mean(axis=1)  # [B, N, 2]
    slope = jnp.einsum("t,btnc->bnc", tc, obs_pos) / jnp.sum(tc * tc)
    tf = jnp.arange(T, T + pred_len, dtype=obs_pos.dtype) - t.mean()
    return mean[:, None] + tf[None, :, None, None] * slope[:, None]


def constant_velocity(obs_pos, pred_len: int = 12):
    """Repeat the last observed displacement."""
    v = obs_pos[:, -1] - obs_pos[:, -2]
    steps = jnp.arange(1, pred_len + 1, dtype=obs_pos.dtype)
    return obs_pos[:, -1][:, None] + steps[None, :, None, None] * v[:, None]


BASELINES = {"linear": linear, "cv": constant_velocity}
