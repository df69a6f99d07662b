"""Padded batches and the epoch plans that index them.

Shapes (B windows, T = 20 frames, N = a bucket size): ``Batch.pos``/``rel`` ``[B, T, N, 2]``,
``mask`` ``[B, N]``, ``wmask`` ``[B]``. A plan is a list of ``(idx [B], n_pad)`` (``-1`` in
``idx`` is an empty filler window) or, for ``batching = "iid"``, of ``IIDStep``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from kagt_jax.data.packing import overflow_size, pack_windows
from kagt_jax.errors import UserError

if TYPE_CHECKING:
    from kagt_jax.data.split import Split


class Batch(NamedTuple):
    """``B`` windows padded to ``N`` pedestrians (a JAX pytree)."""

    pos: np.ndarray  # [B, T, N, 2]
    rel: np.ndarray  # [B, T, N, 2]
    mask: np.ndarray  # [B, N]  (already multiplied by wmask)
    wmask: np.ndarray  # [B]


def bucket_size(n: int, buckets: tuple[int, ...]) -> int:
    """Smallest bucket >= n; beyond every bucket, ``overflow_size(n)`` (a power of two)."""
    for b in buckets:
        if n <= b:
            return b
    return overflow_size(n, max(buckets))


def bucket_sizes(n: np.ndarray, buckets: tuple[int, ...]) -> np.ndarray:
    """``bucket_size`` for every entry of ``n`` at once."""
    n = np.asarray(n)
    b = np.asarray(sorted(buckets))
    i = np.searchsorted(b, n)
    out = b[np.minimum(i, len(b) - 1)]
    for x in np.unique(n[i >= len(b)]):
        out = np.where(n == x, overflow_size(int(x), int(b[-1])), out)
    return out


def make_batch(split: Split, idx: np.ndarray, n_pad: int) -> Batch:
    """Gather windows ``idx`` (``-1`` = an empty filler window) padded to ``n_pad`` pedestrians."""
    idx = np.asarray(idx)
    valid = idx >= 0
    safe = np.where(valid, idx, 0)
    need = int(split.n[safe[valid]].max()) if valid.any() else 1
    if n_pad < need:
        raise ValueError(f"n_pad={n_pad} is smaller than the largest window ({need})")

    def fit(a, axis):
        a = a[safe]
        width = a.shape[axis]
        if width >= n_pad:
            return np.take(a, np.arange(n_pad), axis=axis)
        pad = [(0, 0)] * a.ndim
        pad[axis] = (0, n_pad - width)
        return np.pad(a, pad)

    wm = valid.astype(np.float32)
    return Batch(
        pos=fit(split.pos, 2) * wm[:, None, None, None],
        rel=fit(split.rel, 2) * wm[:, None, None, None],
        mask=fit(split.mask, 1) * wm[:, None],
        wmask=wm,
    )


def eval_plan(split: Split, buckets: tuple[int, ...], nodes_per_batch: int = 2048,
              cap: bool = True):
    """Batches for evaluation: windows grouped by bucket, a fixed batch size per bucket.

    Returns a list of ``(idx [B_b], n_pad)``; ``idx`` is padded with ``-1``. Every window
    appears exactly once. Shapes: one per bucket used. ``cap``: a bucket with few windows
    gets a smaller batch (the next power of two), which saves filler work but makes the
    shapes depend on the split; ``cap=False`` keeps ``nodes_per_batch // b`` everywhere, so
    every split shares the same few compiled shapes.
    """
    plan = []
    sizes = bucket_sizes(split.n, buckets)
    for b in sorted(set(sizes.tolist())):
        members = np.flatnonzero(sizes == b)
        bs = max(1, nodes_per_batch // b)
        if cap:  # no giant filler
            bs = min(bs, 1 << int(np.ceil(np.log2(max(len(members), 1)))))
        for i in range(0, len(members), bs):
            chunk = members[i : i + bs]
            plan.append((np.pad(chunk, (0, bs - len(chunk)), constant_values=-1), int(b)))
    return plan


class IIDStep(NamedTuple):
    """One update of ``batching = "iid"``: the reference's random batch, cut into micro-batches.

    ``chunks``: ``(idx [c], n_pad, ema_w [c])`` per micro-batch (``-1`` = filler, weight 0;
    ``c`` depends only on ``n_pad``); ``ema_w[i] = m (1 - m)^later_i`` with ``later_i``
    the number of the batch's windows after window ``i`` in the batch's random order, so the
    running statistics come out as if the windows had been seen one at a time in that order;
    ``keep = (1 - m)^n_real``.
    """

    chunks: list
    keep: float
    n_real: int


def iid_plan(split: Split, batch_size: int, buckets: tuple[int, ...], seed: int, epoch: int,
             micro_nodes: int, momentum: float = 0.1, packing: str = "buckets",
             widths: tuple[int, ...] = (32, 64)) -> list[IIDStep]:
    """One epoch of the reference's batches at bucketed cost (``batching = "iid"``).

    The windows of the epoch are the same random permutation as ``mode="mixed"`` cut into
    batches of ``batch_size`` (an i.i.d. draw of windows of every size, as the reference
    trains). Each batch is sorted by pedestrian count and packed greedily into micro-batches
    of at most ``micro_nodes`` padded pedestrian slots: a micro-batch padded to bucket ``b``
    holds ``max(1, micro_nodes // b)`` windows (fillers make up the rest), so its shape is one
    of one per bucket and a batch of mostly small windows no longer pays for its largest.

    ``packing = "rows"``: the same batches and weights, packed instead into rows of
    ``widths`` slots, several windows to a row (``kagt_jax.data.packing``): ``chunks`` are
    then ``PackedChunk`` s.
    """
    if packing not in ("buckets", "rows"):
        raise UserError(f"unknown packing {packing!r} (expected 'buckets' or 'rows')")
    rng = np.random.default_rng([seed, epoch])
    perm = rng.permutation(split.num_windows)
    sizes = bucket_sizes(split.n, buckets)
    cap = lambda b: max(1, min(batch_size, micro_nodes // int(b)))
    steps = []
    for i in range(0, len(perm), batch_size):
        batch = perm[i : i + batch_size]
        n = len(batch)
        later = n - 1 - np.arange(n)
        w = momentum * (1.0 - momentum) ** later
        if packing == "rows":
            chunks = pack_windows(split.n[batch], w, batch, widths, micro_nodes)
            steps.append(IIDStep(chunks, float((1.0 - momentum) ** n), n))
            continue
        order = np.argsort(split.n[batch], kind="stable")
        bs = sizes[batch[order]]
        chunks = []
        a = 0
        while a < n:
            j = a
            while j + 1 < n and j + 2 - a <= cap(bs[j + 1]):
                j += 1
            sel = order[a : j + 1]
            c = cap(bs[j])
            idx = np.pad(batch[sel], (0, c - len(sel)), constant_values=-1)
            ew = np.pad(w[sel], (0, c - len(sel))).astype(np.float32)
            chunks.append((idx, int(bs[j]), ew))
            a = j + 1
        steps.append(IIDStep(chunks, float((1.0 - momentum) ** n), n))
    return steps


def train_plan(
    split: Split,
    batch_size: int,
    buckets: tuple[int, ...],
    seed: int,
    epoch: int,
    mode: str = "bucketed",
):
    """One epoch of training batches: a list of ``(idx [B], n_pad)``.

    Deterministic in ``(seed, epoch)``. ``mixed``: a random permutation cut into batches of
    ``batch_size`` (the reference's composition), each padded to the bucket of its largest
    window; the last batch is filled with ``-1`` (empty windows that carry no loss).
    ``bucketed``: the permutation is split by bucket and cut into full batches inside each
    bucket; a bucket's leftover windows (fewer than ``batch_size``) join the next larger
    bucket, so only the top bucket leaves a remainder, which forms one last batch of
    ``W mod batch_size`` windows (a constant, so one extra shape). The batches' order is
    then shuffled. Every window appears exactly once per epoch.
    """
    rng = np.random.default_rng([seed, epoch])
    perm = rng.permutation(split.num_windows)
    sizes = bucket_sizes(split.n, buckets)
    plan = []
    if mode == "mixed":
        for i in range(0, len(perm), batch_size):
            chunk = perm[i : i + batch_size]
            n_pad = int(sizes[chunk].max())
            plan.append((np.pad(chunk, (0, batch_size - len(chunk)), constant_values=-1), n_pad))
        return plan
    if mode != "bucketed":
        raise UserError(f"unknown batching mode {mode!r}")
    carry = np.zeros(0, dtype=perm.dtype)
    levels = sorted(set(sizes.tolist()))
    for b in levels:
        g = np.concatenate([carry, perm[sizes[perm] == b]])
        full = len(g) // batch_size * batch_size
        for i in range(0, full, batch_size):
            plan.append((g[i : i + batch_size], int(b)))
        carry = g[full:]
    if len(carry):
        plan.append((carry, int(levels[-1])))
    order = rng.permutation(len(plan))
    return [plan[i] for i in order]
