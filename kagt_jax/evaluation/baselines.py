"""Deterministic baselines: least-squares linear fit and constant velocity.

Both map ``obs_pos [B, T_obs, N, 2]`` to future positions ``[B, T_pred, N, 2]``.
"""

from __future__ import annotations

import jax.numpy as jnp

from kagt_jax.model.sampling import pedestrian_noise
from kagt_jax.registry import Registry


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




# ----------------------------------------------------------------------------- sampled CV


def sampled_constant_velocity(key, obs_pos, ids, k: int, pred_len: int, heading_sd,
                              speed_sd):
    """``k`` constant-velocity futures ``[k, B, pred_len, N, 2]`` with noisy heading and speed.

    Each sample turns a pedestrian's last observed displacement by ``theta ~ N(0,
    heading_sd)`` (radians) and scales it by ``max(0, 1 + speed_sd * eps)``, ``eps ~ N(0, 1)``,
    then repeats it. Noise streams are per (window ``ids [B]``, pedestrian), as the models'
    (``sampling.pedestrian_noise``), so the numbers do not depend on batching.
    """
    B, _, N, _ = obs_pos.shape
    z = pedestrian_noise(key, ids, N, k, 1)[:, :, 0]  # [k, B, N, 2]
    theta = heading_sd * z[..., 0]
    scale = jnp.maximum(1.0 + speed_sd * z[..., 1], 0.0)
    v = obs_pos[:, -1] - obs_pos[:, -2]  # [B, N, 2]
    c, s = jnp.cos(theta), jnp.sin(theta)
    vx = scale * (c * v[None, ..., 0] - s * v[None, ..., 1])
    vy = scale * (s * v[None, ..., 0] + c * v[None, ..., 1])
    vel = jnp.stack([vx, vy], axis=-1)  # [k, B, N, 2]
    steps = jnp.arange(1, pred_len + 1, dtype=obs_pos.dtype)
    return obs_pos[None, :, -1][:, :, None] + steps[None, None, :, None, None] * vel[:, :, None]


# Spreads searched on a validation split (radians, relative speed): the grid of ``tune``.
SCV_HEADING_GRID = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)
SCV_SPEED_GRID = (0.0, 0.1, 0.2, 0.3, 0.4, 0.6)


# The baselines, declared once. Deterministic ones: ``fn(obs_pos [B, 8, N, 2], pred_len) ->
# [B, pred_len, N, 2]``. ``sampled``: drawn K times with spreads chosen on a val split
# (``kagt_jax.evaluation.evaluate.SampledCV``), not a plain row.
BASELINES = Registry("baseline")
BASELINES.register("linear", linear, label="least-squares line through the 8 observed points",
                   sampled=False)
BASELINES.register("cv", constant_velocity, label="constant velocity", sampled=False)
BASELINES.register("scv", sampled_constant_velocity,
                   label="sampled constant velocity (heading and speed spreads from val)",
                   sampled=True)
