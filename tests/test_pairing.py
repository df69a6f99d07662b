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
