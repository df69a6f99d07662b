"""Property-based tests (hypothesis) of the invariants the core math must keep, over random
sizes and values: padding and pedestrian order change nothing where the definition says so,
the origin does not matter, the metrics' identities, the samplers' shapes and determinism.

``derandomize``: the examples are a fixed function of each test, so CI sees the same cases
every run (a failure prints the smallest example hypothesis found)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kagt_jax.evaluation.metrics import pedestrian_errors
from kagt_jax.model.attention import attention_aggregate, distance_bias
from kagt_jax.model.graph import base_adjacency
from kagt_jax.model.losses import mmd2, nll_per_window
from kagt_jax.model.sampling import pedestrian_noise, sample_displacements

pytestmark = pytest.mark.core
PROFILE = settings(max_examples=10, deadline=None, derandomize=True)
# Sizes come from short lists: eager jax compiles each operation once per shape, so a few
# shapes keep a test to seconds while the values vary freely.


@st.composite
def scenes(draw, k_max=4):
    """``(pred [K, B, T, N, 2], gt [B, T, N, 2], mask [B, N])`` with at least one real
    pedestrian in every window; ``K, B <= 3``, ``T <= 4``, ``N <= 5``."""
    K = draw(st.sampled_from([1, k_max]))
    B, T, N = draw(st.sampled_from([1, 3])), 3, draw(st.sampled_from([1, 5]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    scale = draw(st.sampled_from([0.01, 1.0, 30.0]))
    gt = np.cumsum(rng.normal(0, scale, (B, T, N, 2)), axis=1).astype(np.float32)
    pred = (gt[None] + rng.normal(0, scale, (K, B, T, N, 2))).astype(np.float32)
    mask = (rng.random((B, N)) < 0.7).astype(np.float32)
    mask[:, 0] = 1.0
    return pred, gt, mask


def _errs(pred, gt, mask):
    out = pedestrian_errors(jnp.asarray(pred), jnp.asarray(gt), jnp.asarray(mask), metrics=())
    return {k: np.asarray(v, np.float64) for k, v in out.items()}


@PROFILE
@given(scenes(k_max=1))
def test_best_of_one_is_the_samples_own_error(s):
    pred, gt, mask = s
    e = _errs(pred, gt, mask)
    d = np.linalg.norm(pred[0].astype(np.float64) - gt, axis=-1)  # [B, T, N]
    np.testing.assert_allclose(e["ade"], d.mean(1) * mask, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(e["fde"], d[:, -1] * mask, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(e["joint_ade"], (d.mean(1) * mask).sum(-1), rtol=1e-4, atol=1e-4)


@PROFILE
@given(scenes(), st.integers(0, 3))
def test_a_perfect_sample_scores_zero(s, which):
    pred, gt, mask = s
    pred = pred.copy()
    pred[which % len(pred)] = gt
    e = _errs(pred, gt, mask)
    for k in ("ade", "fde", "sq", "fde_sq", "joint_ade", "joint_fde"):
        assert np.abs(e[k]).max() <= 1e-6, k


@PROFILE
@given(scenes(), st.integers(0, 2**31 - 1), st.floats(-1e3, 1e3), st.floats(-1e3, 1e3))
def test_metrics_ignore_order_padding_and_origin(s, seed, ox, oy):
    pred, gt, mask = s
    rng = np.random.default_rng(seed)
    N = gt.shape[2]
    base = _errs(pred, gt, mask)
    perm = rng.permutation(N)  # the same pedestrians in another order
    e = _errs(pred[:, :, :, perm], gt[:, :, perm], mask[:, perm])
    for k in ("ade", "fde"):
        np.testing.assert_allclose(e[k], base[k][:, perm], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(e["joint_ade"], base["joint_ade"], rtol=1e-5, atol=1e-5)
    # two padded slots holding anything
    junk = rng.normal(0, 50, (pred.shape[0], pred.shape[1], pred.shape[2], 2, 2))
    e = _errs(np.concatenate([pred, junk], 3), np.concatenate([gt, junk[0]], 2),
              np.concatenate([mask, np.zeros((mask.shape[0], 2))], 1))
    np.testing.assert_allclose(e["ade"][:, :N], base["ade"], rtol=1e-6)
    assert np.all(e["ade"][:, N:] == 0)
    np.testing.assert_allclose(e["joint_fde"], base["joint_fde"], rtol=1e-5, atol=1e-5)
    # the origin: float32 keeps about 1e-4 m at 1e3 m
    off = np.array([ox, oy], np.float32)
    e = _errs(pred + off, gt + off, mask)
    np.testing.assert_allclose(e["ade"], base["ade"], atol=5e-4 * (1 + np.abs(off).max() / 100))


@st.composite
def graphs(draw):
    """``rel [B, T, N, 2]``, ``mask [B, N]``."""
    B, T, N = draw(st.sampled_from([1, 2])), 2, draw(st.sampled_from([2, 6]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    rel = rng.normal(0, 0.5, (B, T, N, 2)).astype(np.float32)
    mask = (rng.random((B, N)) < 0.8).astype(np.float32)
    mask[:, 0] = 1.0
    return rel, mask, rng


@PROFILE
@given(graphs())
def test_the_base_graph_is_equivariant_and_ignores_padding(g):
    rel, mask, rng = g
    N = rel.shape[2]
    a = np.asarray(base_adjacency(jnp.asarray(rel), jnp.asarray(mask)))
    perm = rng.permutation(N)
    b = np.asarray(base_adjacency(jnp.asarray(rel[:, :, perm]), jnp.asarray(mask[:, perm])))
    np.testing.assert_allclose(b, a[:, :, perm][:, :, :, perm], rtol=1e-5, atol=1e-6)
    pad = np.where(mask[:, None, :, None] > 0, rel, rng.normal(0, 9, rel.shape))
    c = np.asarray(base_adjacency(jnp.asarray(pad.astype(np.float32)), jnp.asarray(mask)))
    np.testing.assert_allclose(c, a, rtol=1e-6, atol=1e-7)


@PROFILE
@given(graphs(), st.booleans())
def test_attention_is_equivariant_and_ignores_padding(g, with_bias):
    rel, mask, rng = g
    G, M = rel.shape[0] * rel.shape[1], rel.shape[2]
    H, d, C = 2, 3, 2
    q, k, v = (rng.normal(size=(G, M, H, c)).astype(np.float32) for c in (d, d, C))
    m = np.repeat(mask, rel.shape[1], axis=0)
    pos = rel.reshape(G, M, 2) * 5.0
    w = jnp.asarray([0.5, 1.5])

    def agg(q, k, v, m, pos):
        bias = distance_bias(jnp.asarray(pos), jnp.asarray(m), w) if with_bias else None
        return np.asarray(attention_aggregate(jnp.asarray(q), jnp.asarray(k), jnp.asarray(v),
                                              jnp.asarray(m), bias))

    a = agg(q, k, v, m, pos)
    perm = rng.permutation(M)
    b = agg(q[:, perm], k[:, perm], v[:, perm], m[:, perm], pos[:, perm])
    np.testing.assert_allclose(b, a[:, perm], rtol=1e-4, atol=1e-5)
    real = m[:, :, None, None] > 0
    junk = lambda x: np.where(real, x, rng.normal(0, 9, x.shape)).astype(np.float32)
    c = agg(junk(q), junk(k), junk(v), m, pos)
    np.testing.assert_allclose(c[real[..., 0, 0]], a[real[..., 0, 0]], rtol=1e-4, atol=1e-5)
    assert np.all(c[~real[..., 0, 0]] == 0)  # padded nodes aggregate nothing
    # a shift of every position moves no distance
    np.testing.assert_allclose(agg(q, k, v, m, pos + 100.0), a, rtol=1e-3, atol=1e-4)


@PROFILE
@given(graphs())
def test_losses_ignore_padding_and_mmd_is_symmetric(g):
    rel, mask, rng = g
    B, T, N, _ = rel.shape
    out = rng.normal(0, 0.5, (B, T, N, 5)).astype(np.float32)
    real = mask[:, None, :, None] > 0
    a = np.asarray(nll_per_window(jnp.asarray(out), jnp.asarray(rel), jnp.asarray(mask)))
    junk_out = np.where(real, out, rng.normal(0, 3, out.shape)).astype(np.float32)
    junk_rel = np.where(real, rel, rng.normal(0, 3, rel.shape)).astype(np.float32)
    b = np.asarray(nll_per_window(jnp.asarray(junk_out), jnp.asarray(junk_rel),
                                  jnp.asarray(mask)))
    np.testing.assert_allclose(b, a, rtol=1e-6)
    x, y = rel.reshape(-1, 2 * T)[:N], out[..., :2].reshape(-1, 2 * T)[:N]
    w = jnp.asarray(mask[0])
    xy, yx = float(mmd2(x, y, w)), float(mmd2(y, x, w))
    assert xy == pytest.approx(yx, rel=1e-4, abs=1e-6) and xy >= -1e-6


@PROFILE
@given(st.sampled_from([(1, 1, 2, 1), (4, 3, 4, 5)]), st.integers(0, 2**31 - 1))
def test_samples_have_their_shape_and_one_key_gives_one_draw(shape, seed):
    k, B, T, N = shape
    out = jnp.asarray(np.random.default_rng(seed).normal(0, 0.5, (B, T, N, 5)), jnp.float32)
    key = jax.random.key(seed)
    s = sample_displacements(key, out, k)
    assert s.shape == (k, B, T, N, 2)
    np.testing.assert_array_equal(s, sample_displacements(key, out, k))
    ids = jnp.arange(B, dtype=jnp.int32) * 7
    z = pedestrian_noise(key, ids, N, k, T)
    assert z.shape == (k, B, T, N, 2)
    # a window's noise does not depend on which other windows are drawn with it
    np.testing.assert_array_equal(pedestrian_noise(key, ids[-1:], N, k, T)[:, 0], z[:, -1])
