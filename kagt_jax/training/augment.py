"""Training-time augmentation of windows (beyond the paper; ``train.augment_*``, off by default).

``augment(key, pos, rel, rotate, speed)``: each window of ``pos, rel [B, T, N, 2]`` rotated by
its own uniform angle in ``[0, 2 pi)`` (``rotate``) and scaled by its own log-uniform factor in
``[1 / speed, speed]`` (``speed > 1``). The transform is linear and shared by the pedestrians of
a window, so displacements and the differences of positions (all the model sees) transform
alike, and a window's future is transformed with its past. The usual remedy of the field for
shifts of heading and speed between scenes, such as ETH's fast test walkers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Folded into a step's loss key to give the augmentation its own stream.
AUGMENT_STREAM = 0x41554721


def augment(key, pos, rel, rotate: bool, speed: float):
    """``(pos, rel)`` transformed per window (see the module docstring); a no-op without
    ``rotate`` and with ``speed == 1``."""
    if not rotate and speed <= 1.0:
        return pos, rel
    B = rel.shape[0]
    ka, ks = jax.random.split(jax.random.fold_in(key, AUGMENT_STREAM))
    theta = jax.random.uniform(ka, (B,), rel.dtype, 0.0, 2.0 * jnp.pi) if rotate \
        else jnp.zeros((B,), rel.dtype)
    if speed > 1.0:
        ls = jnp.log(jnp.asarray(speed, rel.dtype))
        scale = jnp.exp(jax.random.uniform(ks, (B,), rel.dtype, -ls, ls))
    else:
        scale = jnp.ones((B,), rel.dtype)
    c, s = jnp.cos(theta) * scale, jnp.sin(theta) * scale
    m = jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s, c], -1)], -2)  # [B, 2, 2]: x @ m
    f = lambda x: jnp.einsum("btnk,bkl->btnl", x, m)
    return f(pos), f(rel)
