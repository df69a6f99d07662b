"""Baselines: least-squares linear fit and constant velocity (``obs_pos [B, T_obs, N, 2]`` ->
``[B, T_pred, N, 2]``), sampled constant velocity and a fan of K constant-velocity tracks
(``[K, B, T_pred, N, 2]``, their spreads chosen on a val split).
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


# ----------------------------------------------------------------------------- a CV fan


FAN_HEADINGS = 5  # headings of a fan of K tracks; ceil(K / 5) speeds


def fan_grid(k: int, heading_max, speed_step):
    """``(theta [k], scale [k])`` of a fan of ``k`` constant-velocity tracks: 5 headings
    evenly in ``[-heading_max, heading_max]`` (radians) times ``ceil(k / 5)`` speed factors
    ``1 + speed_step * j`` for ``j = -(ns - 2) .. 1`` (``ns = 4``: 1 - 2s, 1 - s, 1, 1 + s:
    plain constant velocity and slower, one faster), the points nearest plain constant
    velocity first; sample 0 is constant velocity. (Symmetric speed factors without 1 and
    smoothed velocities were measured on the val splits and not taken: docs/decisions.md,
    "A fan of constant-velocity tracks".)"""
    ns = -(-k // FAN_HEADINGS)
    h = jnp.linspace(-1.0, 1.0, FAN_HEADINGS)
    j = jnp.arange(ns, dtype=jnp.float32) - max(ns - 2, 0)
    hh, jj = jnp.meshgrid(h, j, indexing="ij")
    hh, jj = hh.ravel(), jj.ravel()
    order = jnp.argsort(jnp.abs(hh) + jnp.abs(jj) + 1e-3 * jnp.arange(hh.size), stable=True)
    hh, jj = hh[order][:k], jj[order][:k]
    return heading_max * hh, 1.0 + speed_step * jj


def cv_fan(obs_pos, k: int, pred_len: int, heading_max, speed_step):
    """``k`` deterministic constant-velocity futures ``[k, B, pred_len, N, 2]``: each
    pedestrian's last observed displacement turned by ``theta_i`` and scaled by ``scale_i``
    (``fan_grid``), then repeated. No randomness: the same fan for every pedestrian, in its
    own heading."""
    theta, scale = fan_grid(k, heading_max, speed_step)
    v = obs_pos[:, -1] - obs_pos[:, -2]  # [B, N, 2]
    c, s = jnp.cos(theta)[:, None, None], jnp.sin(theta)[:, None, None]
    sc = scale[:, None, None]
    vel = jnp.stack([sc * (c * v[None, ..., 0] - s * v[None, ..., 1]),
                     sc * (s * v[None, ..., 0] + c * v[None, ..., 1])], axis=-1)  # [k, B, N, 2]
    steps = jnp.arange(1, pred_len + 1, dtype=obs_pos.dtype)
    return obs_pos[None, :, -1][:, :, None] + steps[None, None, :, None, None] * vel[:, :, None]


# The fan's spreads searched on a validation split (radians; relative speed step).
FAN_HEADING_GRID = (0.2, 0.3, 0.4, 0.5, 0.6)
FAN_SPEED_GRID = (0.1, 0.15, 0.2, 0.25, 0.3, 0.35)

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
BASELINES.register("fan", cv_fan,
                   label="a fan of K constant-velocity tracks (headings and speeds from val)",
                   sampled=True)
