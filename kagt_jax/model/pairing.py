"""Pairing a learned set's samples across the pedestrians of a window (``SetConfig.assign``):
each pedestrian keeps its own K tracks, only their order changes, so that sample k of every
pedestrian (a joint scene sample) collides less.

Shapes: ``assign_indices(smp [K, B, T, N, 2], mask [B, N]) -> [K, B, T, N, 2]``. The rule
(docs/decisions.md, "A forecaster worth using", rule 5) is a greedy pass in pedestrian index
order; what it costs and how it is computed:

1. ``pair_hits``: for every pair of pedestrians (i, j), j < i, and every pair of samples
   (s, k), whether sample s of i and sample k of j come within ``radius`` at one step or at a
   segment's midpoint, packed as bits over j's samples (``[P, K, W]``: W = ceil(K / 32)
   words, P = N (N - 1) / 2 pairs), from ``points``' layout (a pair's points on the minor
   axis, padded to a width XLA's CPU loop runs fast). The pairs whose samples' boxes are more
   than ``radius`` apart at every point cannot collide: only the others are computed (the
   same hits, bit for bit).
2. ``greedy_perm``: one pedestrian's permutation from its collision counts with the
   pedestrians already placed (a loop over the pedestrians; each step reads the others its
   samples hit only, and counts by shifting their words by its slots' samples).

Pure functions; the measurements behind the layout: ``python bench/pairing_latency.py``
(docs/decisions.md, "The same pairing, computed faster" and "A pairing of 100 pedestrians
in a few milliseconds"); ``python scripts/pairing_check.py``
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
# A pair's points are padded to one of these counts (the least that holds them; beyond, a
# multiple of the last), with points this far out (m): +PAD_M on one side of a pair, -PAD_M
# on the other. XLA's CPU loop over the points ran 1.6-5x faster per point at 24 and 32 points
# than at 8-23 or 28 (AVX-512 and AVX2 alike; ``python bench/pairing_kernel.py``).
POINT_WIDTHS = (24, 32)
PAD_M = 1e6
# The shares of all pairs that the pairs near each other are padded to (the least that holds
# them; more: every pair).
PRUNE_SHARES = (1 / 16, 1 / 8, 1 / 4, 1 / 2)
# The others that each pedestrian's step of the greedy pass reads: those its samples hit,
# padded to the least of these shares of N that holds every pedestrian's (more: all N).
HIT_SHARES = (1 / 2,)


def with_midpoints(x):
    """``[..., T, N, 2]`` -> ``[..., 2T - 1, N, 2]``: the steps and the segments' midpoints."""
    mid = 0.5 * (x[..., 1:, :, :] + x[..., :-1, :, :])
    return jnp.concatenate([x, mid], axis=-3)


def points(tr):
    """``tr [K, T, N, 2]`` -> ``(xa, xb)``, each ``[N, K, 2, S']``: every pedestrian's samples'
    points (steps and midpoints, ``with_midpoints``) with the points on the minor axis, padded
    to ``S'`` (``POINT_WIDTHS``: 24 for the 23 points of 12 steps); ``xa`` (the rows' side) is
    padded with ``+PAD_M``, ``xb`` with ``-PAD_M``, so that a padded point of one is never
    near one of the other."""
    x = jnp.transpose(with_midpoints(tr), (2, 0, 3, 1))  # [N, K, 2, S]
    s = x.shape[-1]
    fit = [w for w in POINT_WIDTHS if w >= s]
    width = fit[0] if fit else -(-s // POINT_WIDTHS[-1]) * POINT_WIDTHS[-1]
    pad = ((0, 0), (0, 0), (0, 0), (0, width - s))
    return (jnp.pad(x, pad, constant_values=PAD_M), jnp.pad(x, pad, constant_values=-PAD_M))


def _hits(pts, ii, jj, radius):
    """``pts = points(tr)``, pairs ``(ii, jj) [P']`` -> ``[P', K, W]`` uint32,
    ``W = ceil(K / 32)`` words: bit b of word w of entry ``[p, s]`` is set when sample s of
    ``ii[p]`` comes within ``radius`` of sample ``32 w + b`` of ``jj[p]`` at a point."""
    xa, xb = pts
    ii, jj = jnp.asarray(ii), jnp.asarray(jj)
    K = xa.shape[1]
    W = -(-K // 32)
    bit = jnp.arange(32, dtype=jnp.uint32)  # [32]: the shifts

    def chunk(ij):
        a, b = xa[ij[0]], xb[ij[1]]  # [P', K, 2, S']
        d2 = (jnp.square(a[:, :, None, 0] - b[:, None, :, 0])
              + jnp.square(a[:, :, None, 1] - b[:, None, :, 1]))  # [P', K (s), K (k), S']
        hit = jnp.any(d2 <= radius * radius, axis=-1).astype(jnp.uint32)  # [P', K (s), K (k)]
        hit = jnp.pad(hit, ((0, 0), (0, 0), (0, 32 * W - K))).reshape(-1, K, W, 32)
        # Distinct bits: the sum is their OR. (A shift, not a where: XLA's CPU loop ran the
        # where's form three times slower.)
        return jnp.sum(jnp.left_shift(hit, bit), axis=-1, dtype=jnp.uint32)  # [P', K, W]

    p = ii.shape[0]
    if p <= PAIR_CHUNK:
        return chunk((ii, jj))
    n = -(-p // PAIR_CHUNK)
    pad = jnp.zeros((n * PAIR_CHUNK - p,), ii.dtype)
    ij = (jnp.concatenate([ii, pad]).reshape(n, PAIR_CHUNK),
          jnp.concatenate([jj, pad]).reshape(n, PAIR_CHUNK))
    return jax.lax.map(chunk, ij).reshape(n * PAIR_CHUNK, K, W)[:p]


def pair_hits(pts, radius, shares=PRUNE_SHARES, needed=None):
    """``pts = points(tr)`` -> ``(hit [P + 1, K, W], row [P])``: the hits of pair p (the
    pairs (i, j), j < i, in ``np.tril_indices(N, -1)`` order) are ``hit[row[p]]`` (``_hits``'
    bits); ``hit[P]`` is 0. The pairs whose boxes (over the samples, at one point) come within
    ``radius`` of each other are computed, padded to the least of ``shares`` (of all pairs)
    that holds them; when none does, every pair. ``needed [N, N]`` (bool, read below the
    diagonal): the pairs (i, j) whose hits are read; the others may be skipped (their hits
    are then 0)."""
    n, k = pts[0].shape[:2]
    w = -(-k // 32)
    ii, jj = np.tril_indices(n, -1)
    p = len(ii)
    caps = sorted({c for c in (int(p * f) for f in shares) if 1 <= c < p})
    none = jnp.zeros((1, k, w), jnp.uint32)

    def every():
        return jnp.concatenate([_hits(pts, ii, jj, radius), none]), jnp.arange(p)

    if not caps:
        return every()
    lo, hi = jnp.min(pts[0], 1), jnp.max(pts[1], 1)  # [N, 2, S']: the pads stay apart
    gap = jnp.maximum(lo[ii] - hi[jj], lo[jj] - hi[ii])  # [P, 2, S']
    near = jnp.any(jnp.all(gap <= radius + BOX_MARGIN_M, axis=1), axis=-1)  # [P]
    if needed is not None:
        near = near & needed[ii, jj]

    def some(cap):
        def run():
            (idx,) = jnp.nonzero(near, size=cap, fill_value=0)
            h = _hits(pts, jnp.asarray(ii)[idx], jnp.asarray(jj)[idx], radius)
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
    real = mask > 0
    js = jnp.arange(N)
    # [N (i), N (j)]: j placed before i, both real (a padded pedestrian keeps its order)
    counted = real[None, :] & real[:, None] & (js[None, :] < js[:, None])
    if M:  # each pedestrian's nearest others by their sample-0 tracks
        gap = jnp.min(jnp.sum(jnp.square(tr[0][:, :, None] - tr[0][:, None]), -1), 0)
        gap = jnp.where(real[None] & ~jnp.eye(N, dtype=bool), gap, jnp.inf)
        nbr = jax.lax.top_k(-gap, M)[1]
        counted = counted & jnp.zeros((N, N), bool).at[js[:, None], nbr].set(True)
    hit, row = pair_hits(points(tr), radius, needed=counted)  # only the counted pairs computed
    none, W = hit.shape[0] - 1, hit.shape[-1]
    # [N (i), N (j)] -> the row of pair (i, j) (``np.tril_indices`` order), or the empty row
    at = js[:, None] * (js[:, None] - 1) // 2 + js[None, :]
    rows = jnp.where(counted, row[jnp.where(counted, at, 0)], none)
    # Each pedestrian's step reads only the others its samples hit (``HIT_SHARES``: the least
    # count that holds every pedestrian's; slot N, the empty row, pads).
    touched = jnp.any(hit != 0, axis=(1, 2))[rows]  # [N (i), N (j)]
    caps = sorted({c for c in (int(N * f) for f in HIT_SHARES) if 1 <= c < N}) + [N]
    which = jnp.sum(jnp.max(jnp.sum(touched, axis=1)) > jnp.asarray(caps[:-1], jnp.int32))

    def loop_with(cap):
        def run():
            (idx,) = jax.vmap(lambda t: jnp.nonzero(t, size=cap, fill_value=N))(touched)
            g = hit[jnp.where(idx < N, jnp.take_along_axis(rows, jnp.minimum(idx, N - 1), 1),
                              none)]  # [N (i), cap, K (s), W]
            init = jnp.broadcast_to(jnp.arange(K, dtype=jnp.int32), (N + 1, K))
            # up to the last real pedestrian (a padded one keeps its order)
            last = jnp.max(jnp.where(real, js + 1, 0))
            return jax.lax.fori_loop(0, last, lambda i, p: place(p, i, idx[i], g[i]),
                                     init)[:N]  # [N, K]
        return run

    def place(perms, i, idx, g):
        # g [cap, K (s), W]: bit k of g[c, s] (word k // 32) is set when sample s of i hits
        # sample k of pedestrian idx[c]. Its slot k' holds sample perms[idx[c], k'], so
        # count[s, k'] sums, over c, bit perms[idx[c], k'] of g[c, s]: shifts, no gather of
        # hits.
        pj = perms[idx]  # [cap, K (k')]
        sh = (pj % 32).astype(jnp.uint32)[:, None, :]  # [cap, 1, K (k')]
        if W == 1:
            word = g
        else:
            word = jnp.take_along_axis(g, jnp.broadcast_to((pj // 32)[:, None, :],
                                                           (g.shape[0], K, K)), axis=2)
        count = jnp.sum(jnp.right_shift(word, sh) & 1, axis=0)  # [K (s), K (k')]
        return perms.at[i].set(greedy_perm(count.astype(tr.dtype)))

    return jax.lax.switch(which, [loop_with(c) for c in caps])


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


__all__ = ["ASSIGN_RADIUS_M", "BOX_MARGIN_M", "HIT_SHARES", "PAD_M", "PAIR_CHUNK", "POINT_WIDTHS",
           "PRUNE_SHARES", "assign_indices", "assign_window", "greedy_perm", "pair_hits",
           "points", "with_midpoints"]
