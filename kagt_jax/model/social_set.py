"""Attention across the pedestrians of a window for the learned set's head (the social set
decoder; ``SetConfig.social``; docs/decisions.md, "A social set decoder").

The per-pedestrian head (``sample_set.SampleSetNet``) reads one pedestrian and its nearest
neighbour. With ``social = L > 0`` its hidden state ``h [B, N, H]`` passes L residual blocks
in which each pedestrian attends to every other real pedestrian of its window, keys and
values made of the other's hidden state and of where the other is and how it moves in the
reader's own frame (``scene_geometry``), so the K tracks of a pedestrian can depend on the
others' (their plans, not only their pasts), and a joint (scene-level) best-of-K loss can
coordinate sample k across pedestrians.

Shapes: ``SocialBlock(h [B, N, H], geom [B, N, N, G], mask [B, N]) -> [B, N, H]``, ``geom``
``sample_set.scene_geometry``'s (j seen from i). A linen module.
"""

from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp


class SocialBlock(nn.Module):
    """One residual block: multi-head attention of each pedestrian over the other real ones
    (``mask [B, N]``; none: no change from attention), then a residual MLP."""

    hidden: int
    heads: int = 4

    @nn.compact
    def __call__(self, h, geom, mask):
        H, nh = self.hidden, self.heads
        dh = H // nh
        split = lambda x: x.reshape(x.shape[:-1] + (nh, dh))
        q = split(nn.Dense(H, name="q")(h))  # [B, N, nh, dh]
        g = nn.gelu(nn.Dense(H, name="geom_in")(geom))  # [B, N, N, H]
        k = split(nn.Dense(H, name="k")(h)[:, None] + nn.Dense(H, name="k_geom")(g))
        v = split(nn.Dense(H, name="v")(h)[:, None] + nn.Dense(H, name="v_geom")(g))
        logit = jnp.einsum("bihd,bijhd->bijh", q, k) / jnp.sqrt(jnp.float32(dh))
        N = h.shape[-2]
        other = (mask[:, None, :] > 0) & ~jnp.eye(N, dtype=bool)[None]  # [B, i, j]
        logit = jnp.where(other[..., None], logit, -1e9)
        w = jnp.exp(logit - jnp.max(logit, axis=2, keepdims=True)) * other[..., None]
        w = w / jnp.maximum(jnp.sum(w, axis=2, keepdims=True), 1e-9)  # alone: all zeros
        att = jnp.einsum("bijh,bijhd->bihd", w, v).reshape(h.shape)
        h = h + nn.Dense(H, name="att_out",
                         kernel_init=nn.initializers.variance_scaling(0.1, "fan_in", "normal"))(att)
        m = nn.gelu(nn.Dense(2 * H, name="mlp_in")(nn.LayerNorm(name="ln")(h)))
        return h + nn.Dense(H, name="mlp_out",
                            kernel_init=nn.initializers.variance_scaling(0.1, "fan_in",
                                                                         "normal"))(m)


__all__ = ["SocialBlock"]
