"""TrajNet++'s trajectory categories, from the ground truth.

``categorize(pos [B, T, N, 2], mask [B, N], obs_len) -> [B, N]`` int32: 1 static (Type I),
2 linear (Type II), 3 interacting (Type III), 4 non-linear (Type IV); 0 on padding. The
first rule that matches wins, in that order (docs/decisions.md, "Field metrics"):

- static: the pedestrian moves less than ``STATIC_M`` = 1 m between the window's first and
  last frame (observed and future ground truth);
- linear: constant velocity from the observation predicts the future with FDE below
  ``LINEAR_FDE_M`` = 0.5 m (TrajNet++ uses an extended Kalman filter here; constant velocity is
  the filter's steady state for a walker at constant speed);
- interacting: at some future step another pedestrian is within ``INTERACT_M`` = 5 m and
  inside ``INTERACT_DEG`` = 15 degrees of the pedestrian's heading (its displacement over
  that step): TrajNet++'s "neighbour in front" test with its default range and angle;
- non-linear: the rest.
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from kagt_jax.evaluation.baselines import constant_velocity

CATEGORIES = ("static", "linear", "interacting", "non-linear")  # codes 1..4
STATIC_M = 1.0
LINEAR_FDE_M = 0.5
INTERACT_M = 5.0
INTERACT_DEG = 15.0


def categorize(pos, mask, obs_len: int = 8):
    """Category codes ``[B, N]`` (see the module docstring)."""
    real = mask > 0
    static = jnp.sqrt(jnp.sum(jnp.square(pos[:, -1] - pos[:, 0]), -1)) < STATIC_M
    fut = pos[:, obs_len:]
    cv = constant_velocity(pos[:, :obs_len], fut.shape[1])
    linear = jnp.sqrt(jnp.sum(jnp.square(cv[:, -1] - fut[:, -1]), -1)) < LINEAR_FDE_M
    head = pos[:, obs_len:] - pos[:, obs_len - 1:-1]  # [B, Tp, N, 2] heading per future step
    rel = fut[:, :, None, :, :] - fut[:, :, :, None, :]  # [B, Tp, i, j, 2]: j seen from i
    dist = jnp.sqrt(jnp.sum(jnp.square(rel), -1))
    hn = jnp.sqrt(jnp.sum(jnp.square(head), -1))  # [B, Tp, N]
    cos = jnp.sum(rel * head[:, :, :, None, :], -1) / jnp.maximum(dist * hn[..., None], 1e-9)
    seen = ((dist <= INTERACT_M) & (cos >= math.cos(math.radians(INTERACT_DEG)))
            & (hn[..., None] > 1e-6))
    N = pos.shape[2]
    other = real[:, None, None, :] & ~jnp.eye(N, dtype=bool)[None, None]
    interacting = jnp.any(seen & other, axis=(1, 3))
    code = jnp.where(static, 1, jnp.where(linear, 2, jnp.where(interacting, 3, 4)))
    return jnp.where(real, code, 0).astype(jnp.int32)
