"""Masked multi-head self-attention that produces graphs (READING section 3).

Head ``i``: ``S_i = softmax(Q_i K_i^T / sqrt(d_k))`` over the real keys, symmetrised
``(S_i + S_i^T) / 2``, ``A_i = D^-1/2 (S_i + I) D^-1/2``; ``head_i = A_i X W_i^V``;
``out = PReLU(concat_i(head_i) W^O)``. Groups ``G`` are frames (spatial graph, nodes =
pedestrians) or pedestrians (temporal graph, nodes = frames).
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from .graph import normalized_adjacency, pair_mask

NEG = -1e9


def attention_adjacency(q, k, mask):
    """Symmetric, degree-normalised attention graphs.

    ``q, k [G, M, H, d]``, ``mask [G, M]`` -> ``[G, H, M, M]``. Padded keys get zero weight,
    padded queries zero rows, and padded nodes zero rows and columns in the result.
    """
    d = q.shape[-1]
    logits = jnp.einsum("gmhd,gnhd->ghmn", q, k) / jnp.sqrt(jnp.asarray(d, q.dtype))
    keym = mask[:, None, None, :] > 0
    logits = jnp.where(keym, logits, NEG)
    s = jax.nn.softmax(logits, axis=-1) * pair_mask(mask)[:, None]
    s = 0.5 * (s + jnp.swapaxes(s, -1, -2))
    return normalized_adjacency(s, mask[:, None, :])


class PReLU(nn.Module):
    """PReLU with one shared slope (PyTorch's default ``nn.PReLU()``, init 0.25)."""

    @nn.compact
    def __call__(self, x):
        a = self.param("alpha", lambda _k: jnp.full((1,), 0.25, jnp.float32))
        return jnp.where(x >= 0, x, a[0] * x)


class AttentionGraphConv(nn.Module):
    """``x [G, M, C]``, ``mask [G, M]`` -> ``([G, M, C], adjacency [G, H, M, M])``."""

    heads: int = 4
    d_k: int = 8

    @nn.compact
    def __call__(self, x, mask):
        G, M, C = x.shape
        H, d = self.heads, self.d_k
        q = nn.Dense(H * d, use_bias=False, name="query")(x).reshape(G, M, H, d)
        k = nn.Dense(H * d, use_bias=False, name="key")(x).reshape(G, M, H, d)
        v = nn.Dense(H * C, use_bias=False, name="value")(x).reshape(G, M, H, C)
        adj = attention_adjacency(q, k, mask)
        heads = jnp.einsum("ghmn,gnhc->gmhc", adj, v).reshape(G, M, H * C)
        out = nn.Dense(C, use_bias=False, name="out")(heads)
        out = PReLU(name="prelu")(out)
        return out * mask[..., None], adj
