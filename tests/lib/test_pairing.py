"""The pairing of a learned set's samples across pedestrians (``SetConfig.assign``; issue 32,
rule 5): it only reorders each pedestrian's own samples, keeps sample 0, and removes the
collisions a reordering can remove."""

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.evaluation.metrics import COLLISION_M, col1, col2
from kagt_jax.model.sample_set import ASSIGN_RADIUS_M, assign_indices


def _line(x0, y0, vx, vy, T=12):
    t = jnp.arange(1, T + 1, dtype=jnp.float32)[:, None]
    return jnp.array([x0, y0], jnp.float32) + t * jnp.array([vx, vy], jnp.float32)


def test_the_radius_is_the_metrics_collision_threshold():
    assert ASSIGN_RADIUS_M == COLLISION_M


def test_a_head_on_meeting_that_a_reordering_avoids_is_avoided():
    """Two walkers meet head on, K = 3 lanes each (y = lane): walker 0 walks +x in lanes
    0, 1, 2; walker 1 walks -x in lanes 5, 1, 2. As drawn, indices 1 and 2 share a lane and
    collide; swapping walker 1's samples 1 and 2 leaves no index in one lane. Sample 0 and
    walker 0 (placed first) stay; Col-I goes from 2/3 to 0."""
    a = jnp.stack([_line(0.0, float(k), 0.5, 0.0) for k in (0, 1, 2)])  # [K, T, 2]
    b = jnp.stack([_line(6.5, float(k), -0.5, 0.0) for k in (5, 1, 2)])
    smp = jnp.stack([a, b], axis=2)[:, None]  # [K, B=1, T, N=2, 2]
    mask = jnp.ones((1, 2), jnp.float32)
    out = assign_indices(smp, mask)
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(smp[0]))
    np.testing.assert_array_equal(np.asarray(out[:, :, :, 0]), np.asarray(smp[:, :, :, 0]))
    np.testing.assert_array_equal(np.asarray(out[1, :, :, 1]), np.asarray(smp[2, :, :, 1]))
    np.testing.assert_array_equal(np.asarray(out[2, :, :, 1]), np.asarray(smp[1, :, :, 1]))
    gt = smp[0]
    np.testing.assert_allclose(np.asarray(col1(smp, gt, mask))[0], [2 / 3, 2 / 3], atol=1e-6)
    np.testing.assert_allclose(np.asarray(col1(out, gt, mask))[0], [0.0, 0.0], atol=1e-6)


def test_it_only_reorders_each_pedestrians_own_samples_and_lowers_col1():
    """Random crowded scenes: per pedestrian the multiset of tracks is unchanged (so every
    per-agent metric, K = 1 and the KDE are), sample 0 is fixed, padded slots are ignored,
    Col-II is unchanged, and the mean Col-I does not rise."""
    K, B, T, N = 8, 4, 12, 6
    k1, k2 = jax.random.split(jax.random.PRNGKey(3))
    start = jax.random.uniform(k1, (1, B, 1, N, 2), minval=0.0, maxval=2.0)
    steps = jax.random.normal(k2, (K, B, T, N, 2)) * 0.15
    smp = start + jnp.cumsum(steps, axis=2)
    mask = jnp.ones((B, N)).at[:, -1].set(0.0)
    out = assign_indices(smp, mask)
    np.testing.assert_array_equal(np.asarray(out[0]), np.asarray(smp[0]))
    a, b = np.asarray(smp), np.asarray(out)
    for w in range(B):
        for n in range(N):
            tracks = [sorted(map(bytes, x[:, w, :, n].reshape(K, -1))) for x in (a, b)]
            assert tracks[0] == tracks[1]
    gt = smp[0]
    c_before = float(np.sum(np.asarray(col1(smp, gt, mask))))
    c_after = float(np.sum(np.asarray(col1(out, gt, mask))))
    assert c_after < c_before
    np.testing.assert_allclose(np.asarray(col2(out, gt, mask)), np.asarray(col2(smp, gt, mask)),
                               atol=1e-6)


def _greedy_by_hand(count):
    """The docstring's greedy, as loops: repeatedly the cheapest (sample, index) pair, cost =
    count + 1e-3 off the diagonal, the first in row-major order among ties; sample 0 stays."""
    K = count.shape[0]
    cost = count.astype(np.float64) + 1e-3 * (1.0 - np.eye(K))
    rows, cols, perm = set(range(1, K)), set(range(1, K)), np.zeros(K, int)
    while rows:
        s, k = min(((s, k) for s in sorted(rows) for k in sorted(cols)),
                   key=lambda sk: cost[sk])
        perm[k] = s
        rows.discard(s)
        cols.discard(k)
    return perm


def _pairing_by_hand(tr, mask, radius, near=0):
    """``assign_window`` as loops over numpy: ``tr [K, T, N, 2]`` -> ``perm [N, K]``."""
    K, _, N, _ = tr.shape
    pts = np.concatenate([tr, 0.5 * (tr[:, 1:] + tr[:, :-1])], axis=1)  # [K, S, N, 2]
    if 0 < near < N:
        d = np.min(np.sum(np.square(tr[0][:, :, None] - tr[0][:, None]), -1), 0)
        d[~(mask[None] > 0) | np.eye(N, dtype=bool)] = np.inf
        nbr = [set(np.argsort(d[i], kind="stable")[:near]) for i in range(N)]
    perms = np.tile(np.arange(K), (N, 1))
    for i in np.flatnonzero(mask > 0):  # a padded pedestrian keeps its order
        count = np.zeros((K, K))
        for j in range(i):
            if mask[j] <= 0 or (0 < near < N and j not in nbr[i]):
                continue
            for s in range(K):
                for k in range(K):
                    a, b = pts[s, :, i], pts[perms[j, k], :, j]
                    d2 = np.square(a[:, 0] - b[:, 0]) + np.square(a[:, 1] - b[:, 1])
                    count[s, k] += bool(np.any(d2 <= np.float32(radius * radius)))
        perms[i] = _greedy_by_hand(count)
    return perms


def test_the_greedy_is_the_docstring_s_rule_on_random_counts():
    from kagt_jax.model.pairing import greedy_perm
    rng = np.random.default_rng(0)
    fn = jax.jit(greedy_perm)
    for trial in range(80):  # small sets, then the served 20 samples with dense, tied counts
        K = int(rng.integers(2, 9)) if trial < 40 else 20
        hi = 3 if trial < 40 else int(rng.integers(2, 12))
        count = rng.integers(0, hi, size=(K, K)) * (rng.random((K, K)) < 0.3 * (trial % 4))
        got = np.asarray(fn(jnp.asarray(count, jnp.float32)))
        np.testing.assert_array_equal(got, _greedy_by_hand(count))


def _crowd(n, k, spread, seed):
    """``[K, T, N, 2]`` random walks from starts in a square of side ``spread * sqrt(n)``."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(0.0, spread * n ** 0.5, size=(1, 1, n, 2))
    return (start + np.cumsum(rng.normal(0.0, 0.2, size=(k, 12, n, 2)), 1)).astype(np.float32)


def test_the_pairing_is_its_rule_by_hand_in_dense_and_sparse_crowds():
    """Dense crowds (every pair computed) and sparse ones (only the pairs whose boxes come
    within the radius), a padded pedestrian, and the nearest-M variant: the permutations are
    the loops' of the rule, exactly."""
    from kagt_jax.model.pairing import assign_window
    for n, spread, near, K in ((9, 0.3, 0, 6), (9, 3.0, 0, 6), (14, 1.0, 0, 6), (14, 3.0, 3, 6),
                               (3, 1.0, 0, 6), (5, 0.3, 0, 35),  # 35: two words of bits
                               (40, 0.3, 0, 6), (40, 2.0, 0, 6)):  # each step reads all / half
        tr = _crowd(n, K, spread, seed=n)
        mask = np.ones(n, np.float32)
        mask[n // 2] = 0.0
        fn = jax.jit(assign_window, static_argnums=(2, 3))
        got = np.asarray(fn(jnp.asarray(tr), jnp.asarray(mask), ASSIGN_RADIUS_M, near))
        np.testing.assert_array_equal(got, _pairing_by_hand(tr, mask, ASSIGN_RADIUS_M, near))


def test_skipping_far_pairs_gives_the_hits_of_every_pair():
    """``pair_hits``: the pruned computation (pairs whose boxes are apart skipped) equals the
    whole one, hit for hit, and the sparse case does take the pruned branch."""
    from kagt_jax.model.pairing import pair_hits, points
    for spread in (0.5, 2.0, 6.0):
        tr = jnp.asarray(_crowd(24, 8, spread, seed=int(spread * 10)))
        pts = points(tr)
        h_all, r_all = pair_hits(pts, ASSIGN_RADIUS_M, shares=())  # every pair
        h, r = pair_hits(pts, ASSIGN_RADIUS_M)
        np.testing.assert_array_equal(np.asarray(h[r]), np.asarray(h_all[r_all]))
        skipped = np.asarray(r) == len(r)  # a skipped pair reads the empty row
        assert skipped.any() == (spread > 0.5)  # dense: every pair computed
        assert np.asarray(h_all).sum() > 0
