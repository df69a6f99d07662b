"""KAGT: attention graphs, variants, masking, losses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from model_apply import apply

from kagt_jax.config import ModelConfig
from kagt_jax.data import load_split, make_batch
from kagt_jax.model.attention import attention_adjacency
from kagt_jax.model.losses import gaussian_nll, mmd2, mmd_loss, multiscale_kernel, nll_loss
from kagt_jax.model.network import MaskedBatchNorm, TrajectoryModel, init_variables

VARIANTS = ["base", "s_graph", "t_graph", "st_graph"]


@pytest.fixture(scope="module")
def windows():
    s = load_split("zara1", "test")
    order = np.argsort(-s.n)
    return s, order[[0, 3, 50, 200, 400]]


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("reshape", ["reference", "transpose"])
def test_padding_invariance_every_variant(variant, reshape, windows):
    s, idx = windows
    model = TrajectoryModel(ModelConfig(variant=variant, reshape=reshape))
    v = init_variables(model, jax.random.PRNGKey(1))
    # Give BatchNorm non-trivial running statistics so test mode is exercised too.
    v["batch_stats"] = jax.tree_util.tree_map(lambda x: x + 0.3, v["batch_stats"])
    nmax = int(s.n[idx].max())
    for train in (False, True):
        small = make_batch(s, idx, nmax)
        big = make_batch(s, idx, 64)
        kw = {"mutable": ["batch_stats"]} if train else {}
        a = apply(model, v, small.rel[:, :8], small.mask, train=train,
                  obs_pos=small.pos[:, :8], **kw)
        b = apply(model, v, big.rel[:, :8], big.mask, train=train, obs_pos=big.pos[:, :8], **kw)
        if train:
            (a, sa), (b, sb) = a, b
            for x, y in zip(jax.tree_util.tree_leaves(sa), jax.tree_util.tree_leaves(sb),
                            strict=True):
                np.testing.assert_allclose(x, y, atol=1e-5)
        a, b = np.asarray(a), np.asarray(b)
        for j, w in enumerate(idx):
            n = int(s.n[w])
            np.testing.assert_allclose(b[j, :, :n], a[j, :, :n], atol=1e-5)
            assert np.all(b[j, :, n:] == 0) and np.all(a[j, :, n:] == 0)
        assert np.all(np.isfinite(b))


def test_attention_ignores_padded_keys_and_is_symmetric():
    rng = np.random.default_rng(0)
    G, M, H, d = 6, 9, 4, 8
    q = rng.normal(size=(G, M, H, d)).astype(np.float32)
    k = rng.normal(size=(G, M, H, d)).astype(np.float32)
    mask = np.ones((G, M), np.float32)
    mask[:, 5:] = 0
    mask[2, 2:] = 0
    a = np.asarray(attention_adjacency(q, k, mask))
    q2, k2 = q.copy(), k.copy()
    q2[mask == 0] = 100 * rng.normal(size=q2[mask == 0].shape)
    k2[mask == 0] = -50.0
    b = np.asarray(attention_adjacency(q2, k2, mask))
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(a, np.swapaxes(a, -1, -2), atol=1e-6)
    pm = mask[:, None, :, None] * mask[:, None, None, :]
    assert np.all(a[np.broadcast_to(pm, a.shape) == 0] == 0)
    assert np.all(a >= 0) and np.all(np.isfinite(a))
    # Degrees of A + I are finite and >= 1: the diagonal of D^-1/2 (A+I) D^-1/2 is positive.
    diag = np.diagonal(a, axis1=-2, axis2=-1)
    assert np.all(diag[np.broadcast_to(mask[:, None], diag.shape) > 0] > 0)


def test_attention_graphs_from_model_are_symmetric(windows):
    s, idx = windows
    model = TrajectoryModel(ModelConfig(variant="st_graph"))
    v = init_variables(model, jax.random.PRNGKey(0))
    b = make_batch(s, idx, 16)
    _, g = apply(model, v, b.rel[:, :8], b.mask, return_graphs=True, obs_pos=b.pos[:, :8])
    for a in g.values():
        a = np.asarray(a)
        np.testing.assert_allclose(a, np.swapaxes(a, -1, -2), atol=1e-6)
        assert np.all(np.isfinite(a))


def test_nll_matches_float64_closed_form():
    rng = np.random.default_rng(1)
    out = rng.normal(size=(3, 12, 4, 5)).astype(np.float32)
    tgt = rng.normal(size=(3, 12, 4, 2)).astype(np.float32)
    mu, sx, sy, rho = out[..., :2], np.exp(out[..., 2].astype(np.float64)), \
        np.exp(out[..., 3].astype(np.float64)), np.tanh(out[..., 4].astype(np.float64))
    dx, dy = tgt[..., 0] - mu[..., 0].astype(np.float64), tgt[..., 1] - mu[..., 1]
    z = (dx / sx) ** 2 + (dy / sy) ** 2 - 2 * rho * dx * dy / (sx * sy)
    pdf = np.exp(-z / (2 * (1 - rho**2))) / (2 * np.pi * sx * sy * np.sqrt(1 - rho**2))
    ref = -np.log(np.maximum(pdf, 1e-20))
    got = np.asarray(gaussian_nll(out, tgt))
    np.testing.assert_allclose(got, ref, rtol=2e-4, atol=2e-4)
    mask = np.array([[1, 1, 0, 0], [1, 1, 1, 1], [1, 0, 0, 0]], np.float32)
    want = np.mean([ref[b][:, mask[b] > 0].mean() for b in range(3)])
    assert abs(float(nll_loss(out, tgt, mask)) - want) < 2e-4


def test_mmd_properties():
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.normal(size=(40, 24)), jnp.float32)
    y = jnp.asarray(rng.normal(size=(40, 24)) + 0.7, jnp.float32)
    w = jnp.ones(40)
    assert abs(float(mmd2(x, x, w))) < 1e-5
    assert float(mmd2(x, y, w)) > 1e-3
    assert abs(float(mmd2(x, y, w)) - float(mmd2(y, x, w))) < 1e-5
    g = jax.grad(lambda y: mmd2(x, y, w))(y)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g).sum()) > 0
    # Zero weights remove points: padding cannot change the value.
    w2 = w.at[30:].set(0.0)
    y2 = y.at[30:].set(1e3)
    assert abs(float(mmd2(x[:30], y[:30], w[:30])) - float(mmd2(x, y2, w2))) < 1e-5


def test_mmd2_equals_the_three_block_formula():
    """``mmd2`` (one quadratic form) against the textbook weighted estimate
    ``wn Kxx wn + wn Kyy wn - 2 wn Kxy wn`` in float64 numpy, and its gradient in y against
    the same formula's autodiff."""
    rng = np.random.default_rng(8)
    m = 50
    x = rng.normal(size=(m, 24))
    y = rng.normal(size=(m, 24)) * 1.2 + 0.3
    w = (rng.uniform(size=m) > 0.3).astype(np.float64)

    def blocks(x, y, w, xp):
        z = xp.concatenate([x, y], axis=0)
        wz = xp.concatenate([w, w], axis=0)
        d2 = xp.sum((z[:, None] - z[None, :]) ** 2, axis=-1)
        ww = wz[:, None] * wz[None, :]
        b0 = xp.sum(d2 * ww) / xp.sum(ww)  # the bandwidth carries no gradient
        b0 = jax.lax.stop_gradient(b0) if xp is jnp else b0
        k = sum(xp.exp(-d2 / (b0 * 2.0**s)) for s in (-2, -1, 0, 1, 2))
        wn = w / xp.sum(w)
        return (wn @ k[:m, :m] @ wn + wn @ k[m:, m:] @ wn - 2.0 * wn @ k[:m, m:] @ wn)

    f32 = lambda a: jnp.asarray(a, jnp.float32)
    want = blocks(x, y, w, np)
    assert want > 1e-3
    assert abs(float(mmd2(f32(x), f32(y), f32(w))) - want) < 1e-5 * max(1.0, want) + 1e-6
    g = jax.grad(lambda yy: mmd2(f32(x), yy, f32(w)))(f32(y))
    g_ref = jax.grad(lambda yy: blocks(f32(x), yy, f32(w), jnp))(f32(y))
    assert float(jnp.abs(g_ref).max()) > 0
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-3, atol=1e-7)


def test_multiscale_kernel_equals_the_sum_of_exponentials():
    rng = np.random.default_rng(4)
    d2 = jnp.asarray(rng.exponential(2.0, (60, 60)), jnp.float32)
    b0 = jnp.float32(1.3)
    direct = lambda d: sum(jnp.exp(-d / (b0 * 2.0**s)) for s in (-2, -1, 0, 1, 2))
    want = direct(d2)
    np.testing.assert_allclose(np.asarray(multiscale_kernel(d2, b0)), np.asarray(want),
                               rtol=5e-6, atol=1e-30)
    g1 = jax.grad(lambda d: jnp.sum(multiscale_kernel(d, b0)))(d2)
    g2 = jax.grad(lambda d: jnp.sum(direct(d)))(d2)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(g2), rtol=2e-5, atol=1e-6)
    # Non-consecutive scales fall back to one exponential each.
    np.testing.assert_allclose(np.asarray(multiscale_kernel(d2, b0, (0, 2))),
                               np.asarray(jnp.exp(-d2 / b0) + jnp.exp(-d2 / (4 * b0))), rtol=1e-6)


def test_mmd_loss_fixed_shape_and_finite_gradients():
    rng = np.random.default_rng(3)
    out = jnp.asarray(rng.normal(size=(8, 12, 6, 5)) * 0.3, jnp.float32)
    tgt = jnp.asarray(rng.normal(size=(8, 12, 6, 2)) * 0.3, jnp.float32)
    mask = jnp.asarray((rng.random((8, 6)) > 0.4), jnp.float32)
    f = lambda o: mmd_loss(jax.random.PRNGKey(0), o, tgt, mask, max_peds=16)
    val, g = jax.value_and_grad(f)(out)
    assert np.isfinite(float(val)) and float(val) > 0
    assert np.all(np.isfinite(np.asarray(g))) and np.abs(np.asarray(g)).max() > 0
    # Padded pedestrians get no gradient, and what their slots hold changes nothing (the
    # value is the formula's, tests/lib/test_losses.py).
    gm = np.abs(np.asarray(g)).sum(axis=(1, 3))
    pad = np.asarray(mask) == 0
    assert pad.any() and np.all(gm[pad] == 0)
    assert (gm[~pad] > 0).sum() == min(16, (~pad).sum())  # the random subset of max_peds
    junk = jnp.where(mask[:, None, :, None] > 0, out, 100.0)
    tjunk = jnp.where(mask[:, None, :, None] > 0, tgt, -50.0)
    assert float(mmd_loss(jax.random.PRNGKey(0), junk, tjunk, mask, max_peds=16)) == float(val)


def test_window_batchnorm_running_stats_equal_sequential_updates():
    rng = np.random.default_rng(4)
    x = jnp.asarray(rng.normal(size=(5, 8, 3, 2)), jnp.float32)
    mask = jnp.asarray([[1, 1, 0], [1, 1, 1], [0, 0, 0], [1, 0, 1], [1, 1, 0]], jnp.float32)
    bn = MaskedBatchNorm(mode="window")
    v = bn.init(jax.random.PRNGKey(0), x, mask, train=False)
    _, upd = bn.apply(v, x, mask, train=True, mutable=["batch_stats"])
    mean, var = np.zeros(2), np.ones(2)
    for b in range(5):
        vals = np.asarray(x[b])[:, np.asarray(mask[b]) > 0].reshape(-1, 2)
        if len(vals) == 0:
            continue
        mean = 0.9 * mean + 0.1 * vals.mean(0)
        var = 0.9 * var + 0.1 * vals.var(0, ddof=1)
    np.testing.assert_allclose(upd["batch_stats"]["mean"], mean, atol=1e-5)
    np.testing.assert_allclose(upd["batch_stats"]["var"], var, atol=1e-5)


@pytest.mark.parametrize("M", [6, 12])
def test_fast_aggregation_equals_explicit_adjacency(M):
    """Both routes of ``attention_aggregate`` (small groups, M <= 7; batched, with and
    without a logit bias and packed windows) against the explicit adjacency, values and
    hand-written gradients against autodiff of the explicit adjacency."""
    from kagt_jax.model.attention import _aggregate_batched, _aggregate_small, attention_aggregate

    rng = np.random.default_rng(5)
    G, H, d, C = 4, 3, 5, 6
    q, k = (rng.normal(size=(G, M, H, d)).astype(np.float32) for _ in range(2))
    v = rng.normal(size=(G, M, H, C)).astype(np.float32)
    bias = -np.abs(rng.normal(size=(G, H, M, M))).astype(np.float32)
    mask = np.ones((G, M), np.float32)
    mask[1, 4:] = 0
    mask[3, 1:] = 0
    mask[2] = 0  # a group of padding only
    seg = np.zeros((G, M), np.int32)
    seg[0, 3:] = 1  # group 0: two windows side by side
    seg[0, 5:] = 2
    w = rng.normal(size=(G, M, H, C)).astype(np.float32)

    def explicit(q, k, v, mask, b=None, sg=None):
        return jnp.einsum("ghmn,gnhc->gmhc", attention_adjacency(q, k, mask, b, sg), v)

    def value(f, *extra):  # each as one program: compiled once, not op by op
        return np.asarray(jax.jit(f)(q, k, v, mask, *extra))

    def grads(f, *extra):  # extra: (bias, [seg]); the bias's gradient too
        def loss(q, k, v, *b):
            return jnp.sum(w * f(q, k, v, mask, *b, *extra[1:]))
        argnums = tuple(range(3 + (len(extra) > 0)))
        return jax.jit(jax.grad(loss, argnums=argnums))(q, k, v, *extra[:1])

    want = value(explicit)
    np.testing.assert_allclose(value(attention_aggregate), want, atol=1e-5)
    g_want = grads(explicit)
    for f in (_aggregate_small, _aggregate_batched):
        np.testing.assert_allclose(value(f), want, atol=1e-5)
        for gs, ge in zip(grads(f), g_want, strict=True):
            assert np.abs(np.asarray(ge)).max() > 0
            np.testing.assert_allclose(np.asarray(gs), np.asarray(ge), atol=1e-5)
    # The batched route with a logit bias and with packed windows: the bias's gradient too.
    for extra in ((bias,), (bias, seg)):
        np.testing.assert_allclose(value(_aggregate_batched, *extra), value(explicit, *extra),
                                   atol=1e-5)
        for gb, ge in zip(grads(_aggregate_batched, *extra), grads(explicit, *extra),
                          strict=True):
            assert np.abs(np.asarray(ge)).max() > 0
            np.testing.assert_allclose(np.asarray(gb), np.asarray(ge), atol=1e-5)
    got = value(_aggregate_batched, None, seg)
    np.testing.assert_allclose(got, value(explicit, None, seg), atol=1e-5)
    assert np.abs(got - want).max() > 1e-3  # the windows do change group 0
