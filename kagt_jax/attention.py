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
# PyTorch nn.Linear default (kaiming_uniform, a = sqrt(5)), as for the model's convs.
INIT = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


def attention_scores(q, k, mask):
    """Masked softmax ``S [G, H, M, M]`` (rows: queries); padded rows and columns are zero."""
    d = q.shape[-1]
    logits = jnp.einsum("gmhd,gnhd->ghmn", q, k) / jnp.sqrt(jnp.asarray(d, q.dtype))
    logits = jnp.where(mask[:, None, None, :] > 0, logits, NEG)
    return jax.nn.softmax(logits, axis=-1) * pair_mask(mask)[:, None]


def attention_adjacency(q, k, mask):
    """Symmetric, degree-normalised attention graphs, explicitly.

    ``q, k [G, M, H, d]``, ``mask [G, M]`` -> ``[G, H, M, M]``. Padded keys get zero weight,
    padded queries zero rows, and padded nodes zero rows and columns in the result.
    """
    s = attention_scores(q, k, mask)
    s = 0.5 * (s + jnp.swapaxes(s, -1, -2))
    return normalized_adjacency(s, mask[:, None, :])


# Groups of at most this many nodes take the block-diagonal route (``_aggregate_small``).
SMALL_GROUP = 8


def attention_aggregate(q, k, v, mask):
    """``attention_adjacency(q, k, mask) @ v`` without building the normalised matrix.

    ``v [G, M, H, C]`` -> ``[G, M, H, C]``. Uses ``deg = 1 + (rowsum(S) + colsum(S)) / 2``
    with ``rowsum(S) = 1`` on real rows, and ``(S + S^T) u = S u + S^T u``: two batched
    matmuls with ``S`` instead of several elementwise passes over ``[G, H, M, M]``.
    Groups of ``M <= SMALL_GROUP`` nodes (the temporal graph, small spatial buckets) use
    ``_aggregate_small``: the same numbers, faster on the CPU (docs/decisions.md).
    """
    if q.shape[1] <= SMALL_GROUP:
        return _aggregate_small(q, k, v, mask)
    return _aggregate_batched(q, k, v, mask)


def _aggregate_batched(q, k, v, mask):
    """``attention_aggregate`` as batched matmuls over ``(G, H)``: the route for larger groups."""
    s = attention_scores(q, k, mask)
    m = mask[:, None, :]  # [G, 1, M]
    deg = 1.0 + 0.5 * (m + jnp.sum(s, axis=-2))  # [G, H, M]
    dinv = jnp.where(m > 0, 1.0 / jnp.sqrt(deg), 0.0)
    u = jnp.swapaxes(v, 1, 2) * dinv[..., None]  # [G, H, M, C]
    su = jnp.einsum("ghmn,ghnc->ghmc", s, u) + jnp.einsum("ghnm,ghnc->ghmc", s, u)
    out = dinv[..., None] * (0.5 * su + u)
    return jnp.swapaxes(out, 1, 2)


def _block_heads(x):
    """``x [G, M, H, F]`` -> block-diagonal ``[G, M * H, H * F]``: row ``(m, h)`` holds
    ``x[g, m, h]`` in column block ``h`` and zeros elsewhere."""
    G, M, H, F = x.shape
    eye = jnp.eye(H, dtype=x.dtype)
    return (x[:, :, :, None, :] * eye[None, None, :, :, None]).reshape(G, M * H, H * F)


def _aggregate_small(q, k, v, mask):
    """``attention_aggregate`` for small groups, in the layout ``[G, M(query), H, N(key)]``.

    XLA's CPU backend runs a batched matmul as one small matmul per batch element, so the
    ``G * H`` per-head products of size ``M x M`` cost far more than their arithmetic. Here
    the heads go into one matmul per group through block-diagonal operands
    (``_block_heads``): ``H`` times the (tiny) arithmetic, ``H`` times fewer calls.
    """
    G, M, H, d = q.shape
    C = v.shape[-1]
    kbd = jnp.swapaxes(_block_heads(k), 1, 2)  # [G, H * d, M * H]: columns (n, h)
    logits = jnp.matmul(q.reshape(G, M, H * d), kbd).reshape(G, M, M, H)  # [g, m, n, h]
    logits = jnp.swapaxes(logits, 2, 3) / jnp.sqrt(jnp.asarray(d, q.dtype))  # [g, m, h, n]
    keys = mask[:, None, None, :]
    s = jax.nn.softmax(jnp.where(keys > 0, logits, NEG), axis=-1)
    s = s * (mask[:, :, None, None] * keys)
    m = mask[:, :, None]  # [G, M, 1]
    deg = 1.0 + 0.5 * (m + jnp.swapaxes(jnp.sum(s, axis=1), 1, 2))  # [G, M, H]
    dinv = jnp.where(m > 0, 1.0 / jnp.sqrt(deg), 0.0)
    u = _block_heads(v * dinv[..., None])  # [G, M * H, H * C]: rows (n, h)
    s_rows = jnp.swapaxes(s, 2, 3).reshape(G, M, M * H)  # [g, m, (n, h)] = S
    s_cols = jnp.transpose(s, (0, 3, 1, 2)).reshape(G, M, M * H)  # [g, m, (n, h)] = S^T
    su = (jnp.matmul(s_rows, u) + jnp.matmul(s_cols, u)).reshape(G, M, H, C)
    return dinv[..., None] * (0.5 * su + v * dinv[..., None])


class PReLU(nn.Module):
    """PReLU with one shared slope (PyTorch's default ``nn.PReLU()``, init 0.25)."""

    @nn.compact
    def __call__(self, x):
        a = self.param("alpha", lambda _k: jnp.full((1,), 0.25, jnp.float32))
        return jnp.where(x >= 0, x, a[0] * x)


class AttentionGraphConv(nn.Module):
    """``x [G, M, C]``, ``mask [G, M]`` -> ``(out [G, M, C], adjacency [G, H, M, M] or None)``.

    The adjacency is built explicitly only when ``return_graph`` (for inspection and tests);
    the forward pass uses ``attention_aggregate``.
    """

    heads: int = 4
    d_k: int = 8

    @nn.compact
    def __call__(self, x, mask, return_graph: bool = False):
        G, M, C = x.shape
        H, d = self.heads, self.d_k
        q = nn.Dense(H * d, use_bias=False, kernel_init=INIT, name="query")(x).reshape(G, M, H, d)
        k = nn.Dense(H * d, use_bias=False, kernel_init=INIT, name="key")(x).reshape(G, M, H, d)
        v = nn.Dense(H * C, use_bias=False, kernel_init=INIT, name="value")(x).reshape(G, M, H, C)
        heads = attention_aggregate(q, k, v, mask).reshape(G, M, H * C)
        out = nn.Dense(C, use_bias=False, kernel_init=INIT, name="out")(heads)
        out = PReLU(name="prelu")(out)
        adj = attention_adjacency(q, k, mask) if return_graph else None
        return out * mask[..., None], adj
