"""Pairing a learned set's samples across the pedestrians of a window (``SetConfig.assign``):
each pedestrian keeps its own K tracks, only their order changes, so that sample k of every
pedestrian (a joint scene sample) collides less.

Shapes: ``assign_indices(smp [K, B, T, N, 2], mask [B, N]) -> [K, B, T, N, 2]``. The rule
(docs/decisions.md, "A forecaster worth using", rule 5) is a greedy pass in pedestrian index
order; what it costs and how it is computed:

1. ``pair_hits``: for every pair of pedestrians (i, j), j < i, and every pair of samples
   (s, k), whether sample s of i and sample k of j come within ``radius`` at one step or at a
   segment's midpoint, packed as bits (``[P, K, W]``: W = ceil(K / 32) words, P = N (N - 1)
   / 2 pairs). The pairs whose samples' boxes are more than ``radius`` apart at every point
   cannot collide: only the others are computed (the same hits, bit for bit).
2. ``greedy_perm``: one pedestrian's permutation from its collision counts with the
   pedestrians already placed (``scan`` over pedestrians).

Pure functions; the measurements behind the layout: ``python bench/pairing_latency.py``
(docs/decisions.md, "The same pairing, computed faster"); ``python scripts/pairing_check.py``
compares the permutations with an earlier commit's code.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# Two pedestrians of radius 0.1 m touch (TrajNet++); the same threshold as the evaluation's
# Col-I (``kagt_jax.evaluation.metrics.COLLISION_M``, checked by a test).
ASSIGN_RADIUS_M = 0.2
# A pair is skipped only when its boxes are this much further apart than the radius, far
# beyond float32 rounding of a squared distance, so that a skipped pair has no hit for sure.
BOX_MARGIN_M = 1e-3
# Pairs whose hits are computed at once (one chunk's points stay in the CPU's cache).
PAIR_CHUNK = 256
# The shares of all pairs that the pairs near each other are padded to (the least that holds
# them; more: every pair).
PRUNE_SHARES = (1 / 16, 1 / 8, 1 / 4, 1 / 2)


def with_midpoints(x):
    """``[..., T, N, 2]`` -> ``[..., 2T - 1, N, 2]``: the steps and the segments' midpoints."""
    mid = 0.5 * (x[..., 1:, :, :] + x[..., :-1, :, :])
    return jnp.concatenate([x, mid], axis=-3)


def _hits(xs, ii, jj, radius):
    """``xs [S, 2, N, K]`` (points, coordinate, pedestrian, sample), pairs ``(ii, jj) [P']``
    -> ``[P', K, W]`` uint32, ``W = ceil(K / 32)`` words: bit b of word w of entry
    ``[p, k]`` is set when sample ``32 w + b`` of ``ii[p]`` comes within ``radius`` of sample
    k of ``jj[p]`` at a point."""
    ii, jj = jnp.asarray(ii), jnp.asarray(jj)
    K = xs.shape[-1]
    W = -(-K // 32)
    bit = jnp.left_shift(jnp.uint32(1), jnp.arange(32, dtype=jnp.uint32))  # [32]

    def chunk(ij):
        ai, aj = xs[:, :, ij[0]], xs[:, :, ij[1]]  # [S, 2, P', K]
        d2 = (jnp.square(ai[:, 0, :, :, None] - aj[:, 0, :, None, :])
              + jnp.square(ai[:, 1, :, :, None] - aj[:, 1, :, None, :]))  # [S, P', K, K]
        hit = jnp.any(d2 <= radius * radius, axis=0)  # [P', K (s), K (k)]
        hit = jnp.pad(hit, ((0, 0), (0, 32 * W - K), (0, 0))).reshape(-1, W, 32, K)
        words = jnp.sum(jnp.where(hit, bit[None, None, :, None], jnp.uint32(0)), axis=2,
                        dtype=jnp.uint32)  # distinct bits: the sum is their OR; [P', W, K]
        return jnp.swapaxes(words, 1, 2)

    p = ii.shape[0]
    if p <= PAIR_CHUNK:
        return chunk((ii, jj))
    n = -(-p // PAIR_CHUNK)
    pad = jnp.zeros((n * PAIR_CHUNK - p,), ii.dtype)
    ij = (jnp.concatenate([ii, pad]).reshape(n, PAIR_CHUNK),
          jnp.concatenate([jj, pad]).reshape(n, PAIR_CHUNK))
    return jax.lax.map(chunk, ij).reshape(n * PAIR_CHUNK, K, W)[:p]


def pair_hits(xs, radius, shares=PRUNE_SHARES, needed=None):
    """``xs [S, 2, N, K]`` -> ``(hit [P + 1, K, W], row [P])``: the hits of pair p (the
    pairs (i, j), j < i, in ``np.tril_indices(N, -1)`` order) are ``hit[row[p]]`` (``_hits``'
    bits); ``hit[P]`` is 0. The pairs whose boxes (over the samples, at one point) come within
    ``radius`` of each other are computed, padded to the least of ``shares`` (of all pairs)
    that holds them; when none does, every pair. ``needed [N, N]`` (bool, read below the
    diagonal): the pairs (i, j) whose hits are read; the others may be skipped (their hits
    are then 0)."""
    _, _, n, k = xs.shape
    w = -(-k // 32)
    ii, jj = np.tril_indices(n, -1)
    p = len(ii)
    caps = sorted({c for c in (int(p * f) for f in shares) if 1 <= c < p})
    none = jnp.zeros((1, k, w), jnp.uint32)

    def every():
        return jnp.concatenate([_hits(xs, ii, jj, radius), none]), jnp.arange(p)

    if not caps:
        return every()
    lo, hi = jnp.min(xs, -1), jnp.max(xs, -1)  # [S, 2, N]
    gap = jnp.maximum(lo[:, :, ii] - hi[:, :, jj], lo[:, :, jj] - hi[:, :, ii])  # [S, 2, P]
    near = jnp.any(jnp.all(gap <= radius + BOX_MARGIN_M, axis=1), axis=0)  # [P]
    if needed is not None:
        near = near & needed[ii, jj]

    def some(cap):
        def run():
            (idx,) = jnp.nonzero(near, size=cap, fill_value=0)
            h = _hits(xs, jnp.asarray(ii)[idx], jnp.asarray(jj)[idx], radius)
            return (jnp.concatenate([h, jnp.zeros((p + 1 - cap, k, w), jnp.uint32)]),
                    jnp.where(near, jnp.cumsum(near) - 1, p))
        return run

    count = jnp.sum(near)
    which = jnp.sum(count > jnp.asarray(caps))  # the first cap that holds them; len: none
    return jax.lax.switch(which, [some(c) for c in caps] + [every])


def greedy_perm(count):
    """One pedestrian: ``count [K, K]`` (``count[s, k]``: collisions of its sample s at index
    k) -> ``perm [K]``, ``perm[k]`` the sample placed at index k. Greedy: the pair (sample,
    index) of least cost first, cost = count + 1e-3 off the diagonal (a tie goes to the
    sample's own index), the first in row-major order among equal costs; sample 0 stays at 0.

    The pairs of cost 0 (the diagonal where count is 0) come first and leave each other in
    place, so they are placed at once. The rest is placed in rounds: order the pairs by
    (cost, row-major index), the greedy's order; a pair that comes first both in its row and
    in its column among the pairs still open is one the greedy takes (nothing before it can
    take its row or column), and taking it leaves every other such pair first in its row and
    column, so each round takes all of them at once. A round takes at least the first open
    pair; the rounds are usually far fewer than the K - 1 picks one at a time, with the same
    permutation."""
    K = count.shape[0]
    cost = count + 1e-3 * (1.0 - jnp.eye(K, dtype=count.dtype))
    ar = jnp.arange(K)
    free = (jnp.diagonal(count) == 0) & (ar > 0)
    perm = jnp.where(free, ar, 0).astype(jnp.int32)
    open_ = ~free & (ar > 0)  # rows (samples) and columns (indices) still to place

    def rnd(c):
        perm, rows, cols = c
        c = jnp.where(rows[:, None] & cols[None, :], cost, jnp.inf)
        best_k = jnp.argmin(c, axis=1)  # each row's first open column (ties: the lower k)
        best_s = jnp.argmin(c, axis=0)  # each column's first open row (ties: the lower s)
        take = rows & (best_s[best_k] == ar)  # first in its row and in its column
        at = jnp.where(take, best_k, K)  # K: out of range, dropped
        return (perm.at[at].set(ar.astype(jnp.int32), mode="drop"), rows & ~take,
                cols.at[at].set(False, mode="drop"))

    return jax.lax.while_loop(lambda c: jnp.any(c[1]), rnd, (perm, open_, open_))[0]


def assign_window(tr, mask, radius, near: int = 0):
    """One window: ``tr [K, T, N, 2]`` -> ``perm [N, K]``, ``perm[i, k]`` the sample of
    pedestrian i placed at index k (see ``assign_indices``). ``near > 0``: collisions are
    counted with the ``near`` pedestrians whose sample-0 tracks come closest only."""
    K, _, N, _ = tr.shape
    M = near if 0 < near < N else 0
    xs = jnp.transpose(with_midpoints(tr), (1, 3, 2, 0))  # [S, 2, N, K]
    real = mask > 0
    js = jnp.arange(N)
    # [N (i), N (j)]: j placed before i, both real (a padded pedestrian keeps its order)
    counted = real[None, :] & real[:, None] & (js[None, :] < js[:, None])
    if M:  # each pedestrian's nearest others by their sample-0 tracks
        gap = jnp.min(jnp.sum(jnp.square(tr[0][:, :, None] - tr[0][:, None]), -1), 0)
        gap = jnp.where(real[None] & ~jnp.eye(N, dtype=bool), gap, jnp.inf)
        nbr = jax.lax.top_k(-gap, M)[1]
        counted = counted & jnp.zeros((N, N), bool).at[js[:, None], nbr].set(True)
    hit, row = pair_hits(xs, radius, needed=counted)  # only the pairs counted are computed
    none = hit.shape[0] - 1
    row = jnp.concatenate([row, jnp.full((N,), none, row.dtype)])  # room for the last slice

    bits = jnp.arange(32, dtype=jnp.uint32)

    def place(perms, i):
        # The pairs (i, j), j < i, are rows i (i - 1) / 2 ... of the pair list, in j order.
        rows = jnp.where(counted[i], jax.lax.dynamic_slice_in_dim(row, i * (i - 1) // 2, N),
                         none)
        # Slot k of pedestrian j holds its sample perms[j, k]: h[j, k] has bit s set when
        # sample s of i hits it.
        h = hit[rows[:, None], perms]  # [N, K (k), W]
        count = jnp.sum(jnp.right_shift(h[..., None], bits) & 1, axis=0)  # [K (k), W, 32]
        perm = greedy_perm(count.reshape(K, -1)[:, :K].T.astype(tr.dtype))
        return perms.at[i].set(perm), perm

    init = jnp.broadcast_to(jnp.arange(K, dtype=jnp.int32), (N, K))
    return jax.lax.scan(place, init, js)[1]  # [N, K]


def assign_indices(smp, mask, radius: float = ASSIGN_RADIUS_M, near: int = 0):
    """Re-pair the pedestrians' samples ``smp [K, B, T, N, 2]`` across a window: pedestrian
    by pedestrian (index order), its samples 1..K-1 go to the indices 1..K-1 greedily, the pair
    (sample, index) with the fewest collisions (within ``radius`` at a step or a segment's
    midpoint) with the pedestrians already placed first; sample 0 (the K = 1 prediction)
    stays. Each pedestrian keeps its own K tracks, only their order changes: per-agent
    best-of-K, K = 1 and the KDE are unchanged; the joint scene samples (sample k of every
    pedestrian) and so Col-I and the joint ADE / FDE change. ``mask [B, N]``. ``near > 0``
    (``SetConfig.assign_near``): each pedestrian's collisions counted with its ``near``
    closest others only (by their sample-0 tracks); with ``near >= N - 1`` the same pairing as
    all. A padded pedestrian (mask 0) keeps its order and counts for nobody."""
    # A loop over the windows rather than vmap: under vmap the pruning's cond would run both
    # of its branches.
    perms = jax.lax.map(lambda a: assign_window(a[0], a[1], radius, near),
                        (jnp.moveaxis(smp, 1, 0), mask))  # [B, N, K]
    idx = jnp.transpose(perms, (2, 0, 1))[:, :, None, :, None]  # [K, B, 1, N, 1]
    return jnp.take_along_axis(smp, idx, axis=0)


__all__ = ["ASSIGN_RADIUS_M", "BOX_MARGIN_M", "PAIR_CHUNK", "PRUNE_SHARES", "assign_indices",
           "assign_window", "greedy_perm", "pair_hits", "with_midpoints"]
