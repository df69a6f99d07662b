"""Graph operations on padded pedestrian batches (pure, batched, masked, jit-able).

Shapes: ``x [..., N, C]`` node features, ``mask [..., N]`` 1.0 for real nodes, adjacencies
``[..., N, N]``. Padded nodes get all-zero rows and columns in every adjacency returned here.

Packed rows (``train.packing = "rows"``): one row of ``N`` slots may hold several windows;
``seg [..., N]`` (int, the slot's window) then keeps every pair mask, and so every graph,
block-diagonal: two nodes are connected only when both are real and ``seg`` agrees.
``seg = None`` is one window per row.
"""

from __future__ import annotations

import jax.numpy as jnp


def pair_mask(mask, seg=None):
    """``[..., N] -> [..., N, N]``: 1.0 where both nodes are real (and, with ``seg [..., N]``,
    of the same window)."""
    pm = mask[..., :, None] * mask[..., None, :]
    if seg is None:
        return pm
    return pm * (seg[..., :, None] == seg[..., None, :]).astype(pm.dtype)


def pair_sqdist(p):
    """``[..., N, 2] -> [..., N, N]``: squared distances ``dx^2 + dy^2`` of all node pairs.

    Written out per coordinate rather than as a sum over a trailing axis of 2: XLA's CPU
    backend ran that reduction as a slow fusion of its own, whose float32 rounding this sum
    does not share in every last bit (docs/decisions.md, "Pairwise distances", has the
    measurement)."""
    dx = p[..., :, None, 0] - p[..., None, :, 0]
    dy = p[..., :, None, 1] - p[..., None, :, 1]
    return dx * dx + dy * dy


def base_kernel(rel, mask, seg=None):
    """Social-STGCNN's kernel on displacements: ``1/||rel_i - rel_j||`` (0 if equal), diag 1.

    ``rel [..., N, 2]``, ``mask [..., N]`` (``seg [..., N]``) -> ``[..., N, N]`` (padded
    rows/cols zero, and pairs of different windows).
    """
    d2 = pair_sqdist(rel)
    pos = d2 > 0
    k = jnp.where(pos, 1.0 / jnp.sqrt(jnp.where(pos, d2, 1.0)), 0.0)
    n = rel.shape[-2]
    eye = jnp.eye(n, dtype=rel.dtype)
    k = k * (1.0 - eye) + eye
    return k * pair_mask(mask, seg)


def sym_normalize(a_hat, mask, seg=None):
    """``D^-1/2 A_hat D^-1/2`` with ``D`` the row sums of ``A_hat``; padded rows/cols zero.

    ``A_hat`` must already include any self loops; its real rows must have positive sums.
    """
    a_hat = a_hat * pair_mask(mask, seg)
    deg = jnp.sum(a_hat, axis=-1)
    inv = jnp.where(deg > 0, 1.0 / jnp.sqrt(jnp.where(deg > 0, deg, 1.0)), 0.0)
    return inv[..., :, None] * a_hat * inv[..., None, :]


def base_adjacency(rel, mask, seg=None):
    """The reference's graph input: normalised Laplacian ``I - D^-1/2 A D^-1/2`` of ``base_kernel``.

    ``rel [B, T, N, 2]`` observed displacements, ``mask [B, N]`` (``seg [B, N]``: packed
    rows) -> ``[B, T, N, N]``.
    Frame 0 (all displacements zero) gives the zero matrix, as in the reference.
    """
    m = jnp.broadcast_to(mask[:, None, :], rel.shape[:-1])
    sg = None if seg is None else jnp.broadcast_to(seg[:, None, :], rel.shape[:-1])
    a = base_kernel(rel, m, sg)
    n = rel.shape[-2]
    eye = jnp.eye(n, dtype=rel.dtype) * pair_mask(m)
    return eye - sym_normalize(a, m, sg)


def normalized_adjacency(a, mask):
    """Degree-normalised ``D^-1/2 (A + I) D^-1/2`` for a learned non-negative ``A [..., N, N]``."""
    n = a.shape[-1]
    return sym_normalize(a + jnp.eye(n, dtype=a.dtype), mask)


def graph_conv(adj, x):
    """Aggregate node features: ``out[..., w, c] = sum_v adj[..., v, w] x[..., v, c]``.

    This is the reference's right-multiplication ``x @ adj`` in a ``[C, N]`` layout; for a
    symmetric ``adj`` it equals ``adj @ x``.
    """
    return jnp.einsum("...vw,...vc->...wc", adj, x)
