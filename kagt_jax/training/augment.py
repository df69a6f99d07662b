"""Training-time augmentation of windows (beyond the paper; ``train.augment_*``, off by default).

``augment(key, pos, rel, rotate, speed, flip)``: each window of ``pos, rel [B, T, N, 2]``
rotated by its own uniform angle in ``[0, 2 pi)`` (``rotate``), scaled by its own log-uniform
factor in ``[1 / speed, speed]`` (``speed > 1``) and mirrored (y -> -y, before the rotation)
with probability 1/2 (``flip``). The transform is linear and shared by the pedestrians of
a window, so displacements and the differences of positions (all the model sees) transform
alike, and a window's future is transformed with its past. The usual remedy of the field for
shifts of heading and speed between scenes, such as ETH's fast test walkers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Folded into a step's loss key to give the augmentation its own stream.
AUGMENT_STREAM = 0x41554721


def augment(key, pos, rel, rotate: bool, speed: float, flip: bool = False, seg=None,
            n_windows: int | None = None):
    """``(pos, rel)`` transformed per window (see the module docstring); a no-op without
    ``rotate`` and ``flip`` and with ``speed == 1``. The flip draws from a stream of its own,
    so the rotations and scales of a run without it are the ones they always were.
    Packed rows (``seg [B, N]``, the slot's window ``0 .. n_windows-1``): one transform per
    window, applied to its slots."""
    if not rotate and speed <= 1.0 and not flip:
        return pos, rel
    B = rel.shape[0] if seg is None else n_windows
    stream = jax.random.fold_in(key, AUGMENT_STREAM)
    ka, ks = jax.random.split(stream)
    theta = jax.random.uniform(ka, (B,), rel.dtype, 0.0, 2.0 * jnp.pi) if rotate \
        else jnp.zeros((B,), rel.dtype)
    if speed > 1.0:
        ls = jnp.log(jnp.asarray(speed, rel.dtype))
        scale = jnp.exp(jax.random.uniform(ks, (B,), rel.dtype, -ls, ls))
    else:
        scale = jnp.ones((B,), rel.dtype)
    c, s = jnp.cos(theta) * scale, jnp.sin(theta) * scale
    f = jnp.ones((B,), rel.dtype)
    if flip:
        f = jnp.where(jax.random.bernoulli(jax.random.fold_in(stream, 2), 0.5, (B,)), -1.0, 1.0)
        f = f.astype(rel.dtype)
    # x @ m: y mirrored by f, then rotated and scaled ([B, 2, 2])
    m = jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s * f, c * f], -1)], -2)
    if seg is None:
        f = lambda x: jnp.einsum("btnk,bkl->btnl", x, m)
    else:
        ms = m[jnp.maximum(seg, 0)]  # [B, N, 2, 2]
        f = lambda x: jnp.einsum("btnk,bnkl->btnl", x, ms)
    return f(pos), f(rel)
