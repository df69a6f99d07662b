"""Masked multi-head self-attention that produces graphs (READING section 3).

Head ``i``: ``S_i = softmax(Q_i K_i^T / sqrt(d_k) + B_i)`` over the real keys, symmetrised
``(S_i + S_i^T) / 2``, ``A_i = D^-1/2 (S_i + I) D^-1/2``; ``head_i = A_i X W_i^V``;
``out = PReLU(concat_i(head_i) W^O)`` (``activation=False``: without the PReLU, the paper's
one activation per graph layer then being the block's). ``B_i`` is an optional logit bias
``[G, H, M, M]``: the spatial graph's distance term ``-w_i ||p_m - p_n||``
(``distance_bias``), zero otherwise. Groups ``G`` are frames (spatial graph, nodes =
pedestrians) or pedestrians (temporal graph, nodes = frames). ``seg [G, M]`` (optional, packed
rows: the window of each node) restricts every softmax and degree to the node's own window.
"""

from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp

from kagt_jax.model.graph import normalized_adjacency, pair_mask, pair_sqdist
from kagt_jax.model.rng import torch_kernel_init

NEG = -1e9
# PyTorch nn.Linear default (kaiming_uniform, a = sqrt(5)), as for the model's convs.
INIT = torch_kernel_init


def attention_scores(q, k, mask, bias=None, seg=None):
    """Masked softmax ``S [G, H, M, M]`` (rows: queries); padded rows and columns are zero.

    ``bias [G, H, M, M]`` (optional) is added to the logits before the softmax; with
    ``seg [G, M]`` a query's keys are the real nodes of its own window."""
    return _scores(q, k, pair_mask(mask, seg)[:, None], bias)


def _scores(q, k, pm, bias=None):
    """``attention_scores`` given the pair mask ``pm [G, 1, M, M]`` (a real query's keys)."""
    d = q.shape[-1]
    logits = jnp.einsum("gmhd,gnhd->ghmn", q, k) / jnp.sqrt(jnp.asarray(d, q.dtype))
    if bias is not None:
        logits = logits + bias
    return jax.nn.softmax(jnp.where(pm > 0, logits, NEG), axis=-1) * pm


def attention_adjacency(q, k, mask, bias=None, seg=None):
    """Symmetric, degree-normalised attention graphs, explicitly.

    ``q, k [G, M, H, d]``, ``mask [G, M]`` -> ``[G, H, M, M]``. Padded keys get zero weight,
    padded queries zero rows, and padded nodes zero rows and columns in the result.
    """
    s = attention_scores(q, k, mask, bias, seg)
    s = 0.5 * (s + jnp.swapaxes(s, -1, -2))
    return normalized_adjacency(s, mask[:, None, :])


# Groups of at most this many nodes take the block-diagonal route (``_aggregate_small``).
# Groups of 8 (the temporal graph's frames) are faster on the batched route since its
# backward pass is written out, groups of 4-6 on this one (docs/decisions.md, "The batched
# attention's backward pass").
SMALL_GROUP = 7


def attention_aggregate(q, k, v, mask, bias=None, seg=None):
    """``attention_adjacency(q, k, mask) @ v`` without building the normalised matrix.

    ``v [G, M, H, C]`` -> ``[G, M, H, C]``. Uses ``deg = 1 + (rowsum(S) + colsum(S)) / 2``
    with ``rowsum(S) = 1`` on real rows, and ``(S + S^T) u`` as one matmul with the
    symmetrised ``S`` instead of several elementwise passes over ``[G, H, M, M]``.
    Groups of ``M <= SMALL_GROUP`` nodes (small spatial buckets) use ``_aggregate_small``:
    the same numbers to rounding, faster on the CPU (docs/decisions.md). A logit
    ``bias`` always takes the batched route (``_aggregate_small``'s hand-written backward
    pass has no bias term), and so do packed rows (``seg``).
    """
    if bias is None and seg is None and q.shape[1] <= SMALL_GROUP:
        return _aggregate_small(q, k, v, mask)
    return _aggregate_batched(q, k, v, mask, bias, seg)


def distance_bias(pos, mask, weight):
    """The spatial graph's distance term: ``-weight[h] * ||pos_m - pos_n||`` ``[G, H, M, M]``.

    ``pos [G, M, 2]`` positions (metres) of the nodes of each group, ``weight [H] >= 0``:
    nearer pairs get larger logits ("pairs with close distance will obtain larger
    coefficients", the paper's spatial graph). Padded nodes get 0 (they are masked anyway).
    The distance's gradient at ``m == n`` (zero distance) is defined as 0.
    """
    d2 = pair_sqdist(pos)
    pos_d = d2 > 0
    dist = jnp.where(pos_d, jnp.sqrt(jnp.where(pos_d, d2, 1.0)), 0.0)
    dist = dist * mask[:, :, None] * mask[:, None, :]
    return -weight[None, :, None, None] * dist[:, None]


def _aggregate_batched(q, k, v, mask, bias=None, seg=None):
    """``attention_aggregate`` as batched matmuls over ``(G, H)``: the route for larger groups.

    ``(S + S^T) u`` as one matmul with the symmetrised ``S``, and a hand-written backward
    pass (``_batched_backward``) that uses its symmetry: autodiff of ``S u + S^T u`` costs
    six matmuls over ``[G, H, M, M]`` and several passes over it more (docs/decisions.md,
    "The batched attention's backward pass"). The tests check both against autodiff of the
    explicit adjacency. The mask and the pair mask get zero cotangents; as for any
    ``custom_vjp``, forward-mode differentiation (``jax.jvp``) is not defined through it.
    """
    pm = pair_mask(mask, seg)[:, None]  # [G, 1, M, M]: a real query's keys (of its window)
    if bias is not None:
        G, M, H, _ = q.shape
        bias = jnp.broadcast_to(bias, (G, H, M, M))
    return _batched(q, k, v, mask, pm, bias)


def _batched_forward(q, k, v, mask, pm, bias):
    """The forward pass of ``_aggregate_batched`` and what its backward pass needs."""
    s = _scores(q, k, pm, bias)
    m = mask[:, None, :]  # [G, 1, M]
    r = jnp.where(m > 0, jax.lax.rsqrt(1.0 + 0.5 * (m + jnp.sum(s, axis=-2))), 0.0)  # [G, H, M]
    vh = jnp.swapaxes(v, 1, 2)  # [G, H, M, C]
    u = vh * r[..., None]
    ssym = s + jnp.swapaxes(s, -1, -2)
    z = 0.5 * jnp.einsum("ghmn,ghnc->ghmc", ssym, u) + u
    out = jnp.swapaxes(r[..., None] * z, 1, 2)
    return out, (q, k, vh, s, pm, ssym, r, u, z, mask, bias)


def _batched_backward(res, g):
    """As ``_small_backward``, in the ``[G, H, M, N]`` layout; ``ssym`` is symmetric, so
    ``ssym^T a = ssym a``. The softmax's backward takes ``S`` for the probabilities: they
    are equal on every real query's row, and a padded row's cotangent is zero either way.
    The bias (``None`` or ``[G, H, M, M]``) gets the logits' cotangent."""
    q, k, vh, s, pm, ssym, r, u, z, mask, bias = res
    d = q.shape[-1]
    a = r[..., None] * jnp.swapaxes(g, 1, 2)  # [G, H, M, C]
    du = 0.5 * jnp.einsum("ghmn,ghnc->ghmc", ssym, a) + a
    dc = -0.25 * r * r * r * jnp.sum(jnp.swapaxes(g, 1, 2) * z + du * vh, axis=-1)  # [G, H, N]
    x = jnp.einsum("ghmc,ghnc->ghmn", a, u)  # x[m, n] = a_m . u_n
    ds = (0.5 * (x + jnp.swapaxes(x, -1, -2)) + dc[:, :, None, :]) * pm
    dl = s * (ds - jnp.sum(ds * s, axis=-1, keepdims=True))  # the logits' cotangent
    dls = dl / jnp.sqrt(jnp.asarray(d, q.dtype))
    dq = jnp.einsum("ghmn,gnhd->gmhd", dls, k)
    dk = jnp.einsum("ghmn,gmhd->gnhd", dls, q)
    dv = jnp.swapaxes(r[..., None] * du, 1, 2)
    return (dq, dk, dv, jnp.zeros_like(mask), jnp.zeros_like(pm),
            None if bias is None else dl)


@jax.custom_vjp
def _batched(q, k, v, mask, pm, bias):
    """``_aggregate_batched`` given the pair mask ``pm [G, 1, M, M]`` and the logit bias
    (``None`` or ``[G, H, M, M]``)."""
    return _batched_forward(q, k, v, mask, pm, bias)[0]


_batched.defvjp(_batched_forward, _batched_backward)


def _block_heads(x):
    """``x [G, M, H, F]`` -> block-diagonal ``[G, M * H, H * F]``: row ``(m, h)`` holds
    ``x[g, m, h]`` in column block ``h`` and zeros elsewhere."""
    G, M, H, F = x.shape
    eye = jnp.eye(H, dtype=x.dtype)
    return (x[:, :, :, None, :] * eye[None, None, :, :, None]).reshape(G, M * H, H * F)


def _small_forward(q, k, v, mask):
    """The forward pass of ``_aggregate_small`` and what its backward pass needs.

    Layout ``[G, M(query), N(key), H]`` for the attention; ``S + S^T`` is applied in one
    matmul (``(S + S^T) u = S u + S^T u``).
    """
    G, M, H, d = q.shape
    C = v.shape[-1]
    kbd = jnp.swapaxes(_block_heads(k), 1, 2)  # [G, H * d, M * H]: columns (n, h)
    logits = jnp.matmul(q.reshape(G, M, H * d), kbd).reshape(G, M, M, H) / math.sqrt(d)
    keys = mask[:, None, :, None]
    pm = mask[:, :, None, None] * keys  # [G, M, N, 1]: both nodes real
    p = jax.nn.softmax(jnp.where(keys > 0, logits, NEG), axis=2)
    s = p * pm
    m = mask[:, :, None]  # [G, M, 1]
    r = jnp.where(m > 0, jax.lax.rsqrt(1.0 + 0.5 * (m + jnp.sum(s, axis=1))), 0.0)  # [G, M, H]
    u = v * r[..., None]
    ssym = (s + jnp.swapaxes(s, 1, 2)).reshape(G, M, M * H)  # rows m, columns (n, h)
    z = 0.5 * jnp.matmul(ssym, _block_heads(u)).reshape(G, M, H, C) + u
    return r[..., None] * z, (q, k, v, mask, p, pm, ssym, r, u, z)


@jax.custom_vjp
def _aggregate_small(q, k, v, mask):
    """``attention_aggregate`` for small groups (``M <= SMALL_GROUP``), same numbers.

    XLA's CPU backend runs a batched matmul as one small matmul per batch element, so the
    ``G * H`` per-head products of size ``M x M`` cost far more than their arithmetic. Here
    the heads go into one matmul per group through block-diagonal operands
    (``_block_heads``): ``H`` times the (tiny) arithmetic, ``H`` times fewer calls. The
    backward pass is written out (``_small_backward``: four such matmuls) because autodiff
    of this forward pass costs about 40% more on the CPU; the tests check it against
    autodiff of ``_aggregate_batched``. The mask gets a zero cotangent.
    """
    return _small_forward(q, k, v, mask)[0]


def _small_backward(res, g):
    """With ``a = r g``: ``du = (S + S^T) a / 2 + a``, ``dv = r du``; ``dS = (a u^T + u a^T) / 2``
    plus the degree's share ``dc = -r^3 (g . z + du . v) / 4`` on every entry of column
    ``n``; then the softmax backward and ``dq = dL k``, ``dk = dL^T q`` (scaled by
    ``1 / sqrt(d)``)."""
    q, k, v, mask, p, pm, ssym, r, u, z = res
    G, M, H, d = q.shape
    C = v.shape[-1]
    a = r[..., None] * g
    du = 0.5 * jnp.matmul(ssym, _block_heads(a)).reshape(G, M, H, C) + a
    dc = -0.25 * r * r * r * jnp.sum(g * z + du * v, axis=-1)  # [G, N, H]
    x = jnp.matmul(a.reshape(G, M, H * C), jnp.swapaxes(_block_heads(u), 1, 2))
    x = x.reshape(G, M, M, H)  # x[m, n, h] = a[m, h] . u[n, h]
    ds = (0.5 * (x + jnp.swapaxes(x, 1, 2)) + dc[:, None]) * pm
    dl = p * (ds - jnp.sum(ds * p, axis=2, keepdims=True)) / math.sqrt(d)
    dq = jnp.matmul(dl.reshape(G, M, M * H), _block_heads(k)).reshape(G, M, H, d)
    dk = jnp.matmul(jnp.swapaxes(dl, 1, 2).reshape(G, M, M * H), _block_heads(q))
    return dq, dk.reshape(G, M, H, d), r[..., None] * du, jnp.zeros_like(mask)


_aggregate_small.defvjp(_small_forward, _small_backward)


class PReLU(nn.Module):
    """PReLU with one shared slope (PyTorch's default ``nn.PReLU()``, init 0.25)."""

    @nn.compact
    def __call__(self, x):
        a = self.param("alpha", lambda _k: jnp.full((1,), 0.25, jnp.float32))
        return jnp.where(x >= 0, x, a[0] * x)


# softplus(DIST_INIT) = 1: the distance term starts at one logit per metre.
DIST_INIT = 0.5413248546129181


class AttentionGraphConv(nn.Module):
    """``x [G, M, C]``, ``mask [G, M]`` -> ``(out [G, M, C], adjacency [G, H, M, M] or None)``.

    The adjacency is built explicitly only when ``return_graph`` (for inspection and tests);
    the forward pass uses ``attention_aggregate``. ``activation``: the PReLU on the output
    (``model.attn_act = "inner"``); without it the layer is linear in its values.
    ``pos [G, M, 2]`` (with ``distance``): node positions for the distance term, whose
    per-head weight ``softplus(dist_w)`` is learned (init 1 per metre). ``seg [G, M]``:
    the window of each node of a packed row (``None``: one window per group).
    """

    heads: int = 4
    d_k: int = 8
    activation: bool = True
    distance: bool = False

    @nn.compact
    def __call__(self, x, mask, return_graph: bool = False, pos=None, seg=None):
        G, M, C = x.shape
        H, d = self.heads, self.d_k
        q = nn.Dense(H * d, use_bias=False, kernel_init=INIT, name="query")(x).reshape(G, M, H, d)
        k = nn.Dense(H * d, use_bias=False, kernel_init=INIT, name="key")(x).reshape(G, M, H, d)
        v = nn.Dense(H * C, use_bias=False, kernel_init=INIT, name="value")(x).reshape(G, M, H, C)
        bias = None
        if self.distance:
            if pos is None:
                raise ValueError("a distance-aware attention needs the nodes' positions (pos)")
            w = jax.nn.softplus(self.param("dist_w", nn.initializers.constant(DIST_INIT), (H,)))
            bias = distance_bias(pos, mask, w)
        heads = attention_aggregate(q, k, v, mask, bias, seg).reshape(G, M, H * C)
        out = nn.Dense(C, use_bias=False, kernel_init=INIT, name="out")(heads)
        if self.activation:
            out = PReLU(name="prelu")(out)
        adj = attention_adjacency(q, k, mask, bias, seg) if return_graph else None
        return out * mask[..., None], adj
