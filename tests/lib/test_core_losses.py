"""Core math, losses and sampling: ``model/losses.py`` and ``model/sampling.py`` against
float64 numpy transcriptions of their definitions, on tiny inputs (the ``core`` marker; see
tests/lib/test_core_graph.py)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.model import losses as lo
from kagt_jax.model import sampling as sa

pytestmark = pytest.mark.core


def _out(seed, B=2, T=3, N=4, r_scale=0.5):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(0.2, 0.3, (B, T, N, 2)), rng.normal(-0.5, 0.4, (B, T, N, 2)),
                           rng.normal(0.0, r_scale, (B, T, N, 1))], -1)


def _np_nll(out, target):
    """``-log max(pdf, 1e-20)`` of the bivariate normal, float64."""
    mx, my = out[..., 0], out[..., 1]
    sx, sy, rho = np.exp(out[..., 2]), np.exp(out[..., 3]), np.tanh(out[..., 4])
    zx, zy = (target[..., 0] - mx) / sx, (target[..., 1] - my) / sy
    q = (zx ** 2 + zy ** 2 - 2 * rho * zx * zy) / (1 - rho ** 2)
    pdf = np.exp(-0.5 * q) / (2 * math.pi * sx * sy * np.sqrt(1 - rho ** 2))
    return -np.log(np.maximum(pdf, 1e-20))


def _j(*xs):
    return [jnp.asarray(x, jnp.float32) for x in xs]


def test_gaussian_nll_is_the_bivariate_normal_with_the_reference_floor():
    out = _out(0)
    tgt = out[..., :2] + np.random.default_rng(1).normal(0, 0.5, out.shape[:-1] + (2,))
    tgt[0, 0, 0] = out[0, 0, 0, :2] + 40.0  # far out: the pdf floor 1e-20
    want = _np_nll(out, tgt)
    assert want[0, 0, 0] == pytest.approx(-math.log(1e-20))
    np.testing.assert_allclose(lo.gaussian_nll(*_j(out, tgt)), want, rtol=1e-5, atol=1e-5)
    # where tanh saturates (r >= R_SAFE) the value is the same density (float64 here)
    big = out.copy()
    big[..., 4] = 6.0
    tgt_b = big[..., :2] + 1e-3
    np.testing.assert_allclose(lo.gaussian_nll(*_j(big, tgt_b)), _np_nll(big, tgt_b),
                               rtol=1e-4, atol=1e-3)


def test_nll_per_window_and_the_batch_mean_weigh_real_pedestrians_only():
    out, B, N = _out(2), 2, 4
    tgt = out[..., :2] + 0.3
    mask = np.array([[1, 1, 0, 0], [1, 1, 1, 1]], float)
    pt = _np_nll(out, tgt)  # [B, T, N]
    want = np.array([pt[b][:, mask[b] > 0].mean() for b in range(B)])
    got = lo.nll_per_window(*_j(out, tgt, mask))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(lo.nll_loss(*_j(out, tgt, mask)), want.mean(), rtol=1e-5)
    # a filler window (no real pedestrian) counts 0 and is not in the mean
    mask3 = np.concatenate([mask, np.zeros((1, N))])
    out3, tgt3 = np.concatenate([out, out[:1]]), np.concatenate([tgt, tgt[:1]])
    w3 = lo.nll_per_window(*_j(out3, tgt3, mask3))
    assert float(w3[2]) == 0.0
    np.testing.assert_allclose(lo.nll_loss(*_j(out3, tgt3, mask3)), want.mean(), rtol=1e-5)
    # packed rows: windows 0 and 1 in slots of both rows; the means are per window
    seg = np.array([[0, 0, 1, 1], [1, 0, -1, 1]])
    got = lo.nll_per_window(*_j(out, tgt, np.ones((B, N))), jnp.asarray(seg), n_windows=2)
    for w in (0, 1):
        sel = [pt[b, :, n] for b in range(B) for n in range(N) if seg[b, n] == w]
        assert float(got[w]) == pytest.approx(np.mean(sel), rel=1e-5)


def test_the_multiscale_kernel_is_the_sum_of_its_gaussians():
    d2 = np.array([0.0, 0.1, 1.0, 4.0, 30.0])
    for scales in ((-2, -1, 0, 1, 2), (0, 1), (3,), (-1, 2)):
        want = sum(np.exp(-d2 / (1.7 * 2.0 ** k)) for k in scales)
        got = lo.multiscale_kernel(jnp.asarray(d2, jnp.float32), 1.7, scales)
        np.testing.assert_allclose(got, want, rtol=1e-5)


def _np_mmd2(x, y, w, scales=(-2, -1, 0, 1, 2)):
    z, wz = np.concatenate([x, y]), np.concatenate([w, w])
    d2 = np.sum((z[:, None] - z[None]) ** 2, -1)
    ww = wz[:, None] * wz[None]
    b0 = max(np.sum(d2 * ww) / max(np.sum(ww), 1e-12), 1e-6)
    kern = lambda a, b: sum(np.exp(-np.sum((a[:, None] - b[None]) ** 2, -1) / (b0 * 2.0 ** s))
                            for s in scales)
    wn = w / w.sum()
    return wn @ kern(x, x) @ wn + wn @ kern(y, y) @ wn - 2 * wn @ kern(x, y) @ wn


def test_mmd2_is_the_weighted_biased_estimate():
    rng = np.random.default_rng(3)
    x, y = rng.normal(0, 1, (6, 4)), rng.normal(0.5, 1.2, (6, 4))
    w = np.array([1, 1, 0, 1, 1, 0], float)
    got = float(lo.mmd2(*_j(x, y, w)))
    assert got == pytest.approx(_np_mmd2(x, y, w), rel=1e-4)
    assert float(lo.mmd2(*_j(x, x, w))) == pytest.approx(0.0, abs=1e-6)
    # a zero-weight row changes nothing
    y2 = y.copy()
    y2[2] += 100.0
    assert float(lo.mmd2(*_j(x, y2, w))) == pytest.approx(got, rel=1e-4)
    # the gradient does not flow through the bandwidth b0 (stop_gradient): a finite
    # difference of the formula with b0 held fixed
    g = np.asarray(jax.grad(lambda yy: lo.mmd2(jnp.asarray(x, jnp.float32), yy,
                                               jnp.asarray(w, jnp.float32)))(*_j(y)))
    z, wz = np.concatenate([x, y]), np.concatenate([w, w])
    d2 = np.sum((z[:, None] - z[None]) ** 2, -1)
    b0 = np.sum(d2 * wz[:, None] * wz[None]) / np.sum(wz[:, None] * wz[None])

    def fixed(yy):
        kern = lambda a, b: sum(np.exp(-np.sum((a[:, None] - b[None]) ** 2, -1) / (b0 * 2.0 ** s))
                                for s in (-2, -1, 0, 1, 2))
        wn = w / w.sum()
        return wn @ kern(x, x) @ wn + wn @ kern(yy, yy) @ wn - 2 * wn @ kern(x, yy) @ wn

    e = np.zeros_like(y)
    e[1, 2] = 1e-5
    fd = (fixed(y + e) - fixed(y - e)) / 2e-5
    assert g[1, 2] == pytest.approx(fd, rel=2e-2, abs=1e-5)


def test_the_unsquared_form_and_the_total_loss():
    out, B, N = _out(4, T=12), 2, 4
    tgt = out[..., :2] + 0.2
    mask = np.ones((B, N))
    key = jax.random.key(1)
    a = _j(out, tgt, mask)
    sq = float(lo.mmd_loss(key, *a))
    un = float(lo.mmd_loss(key, *a, form="unsquared"))
    assert un == pytest.approx(math.sqrt(max(sq, 0.0) + 1e-8), rel=1e-5)
    total, (nll, mmd) = lo.total_loss(key, *a, 0.3)
    assert float(nll) == pytest.approx(float(lo.nll_loss(*a)), rel=1e-6)
    assert float(mmd) == pytest.approx(sq, rel=1e-6)
    assert float(total) == pytest.approx(float(nll) + 0.3 * sq, rel=1e-6)
    total_u, (_, mu) = lo.total_loss(key, *a, 2.0, form="unsquared")
    assert float(total_u) == pytest.approx(float(nll) + 2.0 * un, rel=1e-5)
    assert sq > 0.0 and sq != pytest.approx(un)


# ----------------------------------------------------------------------------- sampling


def test_displacements_are_the_reparameterised_bivariate_normal():
    out = _out(5, r_scale=0.8)
    z = np.random.default_rng(6).normal(size=(3,) + out.shape[:-1] + (2,))
    mx, my = out[..., 0], out[..., 1]
    sx, sy, rho = np.exp(out[..., 2]), np.exp(out[..., 3]), np.tanh(out[..., 4])
    for tau in (1.0, 0.5):
        want = np.stack([mx + tau * sx * z[..., 0],
                         my + tau * sy * (rho * z[..., 0] + np.sqrt(1 - rho ** 2) * z[..., 1])],
                        -1)
        got = sa.sample_displacements(None, *_j(out), 3, noise=jnp.asarray(z, jnp.float32),
                                      tau=tau)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # drawn from the key: standard normals of the key, the same draw twice
    d1 = sa.sample_displacements(jax.random.key(2), *_j(out), 2)
    d2 = sa.sample_displacements(jax.random.key(2), *_j(out), 2)
    assert d1.shape == (2,) + out.shape[:-1] + (2,) and np.array_equal(d1, d2)
    assert not np.array_equal(d1[0], d1[1])


def test_absolute_positions_and_the_mean_trajectory():
    rng = np.random.default_rng(7)
    rel = rng.normal(size=(2, 3, 4, 2))
    last = rng.normal(size=(2, 4, 2))
    got = sa.to_absolute(*_j(rel, last))
    want = last[:, None] + np.cumsum(rel, axis=-3)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    out = _out(8, B=2, T=3, N=4)
    np.testing.assert_allclose(sa.mean_trajectory(*_j(out, last)),
                               last[:, None] + np.cumsum(out[..., :2], axis=1), rtol=1e-5,
                               atol=1e-5)


def test_trajectories_with_window_ids_use_each_pedestrians_own_noise():
    out = _out(9, B=2, T=3, N=3)
    last = np.zeros((2, 3, 2))
    key = jax.random.key(4)
    ids = jnp.array([5, 9])
    got = sa.sample_trajectories(key, *_j(out, last), 4, ids=ids)
    z = np.asarray(sa.pedestrian_noise(key, ids, 3, 4, 3))
    want = sa.to_absolute(sa.sample_displacements(None, *_j(out), 4, jnp.asarray(z)),
                          jnp.asarray(last, jnp.float32))
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # window 9 alone draws the same noise as in the pair: independent of batching
    z9 = np.asarray(sa.pedestrian_noise(key, jnp.array([9]), 3, 4, 3))
    np.testing.assert_array_equal(z9[:, 0], z[:, 1])
    # pedestrian j of window w is normal(fold_in(fold_in(key, w), j))
    from kagt_jax.model import rng

    k = jax.random.fold_in(jax.random.fold_in(key, 9), 2)
    np.testing.assert_array_equal(z[:, 1, :, 2], rng.normal(k, (4, 3, 2)))
    with pytest.raises(ValueError, match="window ids"):
        sa.sample_trajectories(key, *_j(out, last), 4, sampler="qmc")
    no_ids = sa.sample_trajectories(key, *_j(out, last), 4)
    np.testing.assert_allclose(no_ids, sa.to_absolute(sa.sample_displacements(
        key, *_j(out), 4), jnp.asarray(last, jnp.float32)), rtol=1e-6)


def test_the_ar1_matrix_is_the_recursion():
    for c in (0.0, 0.6, 1.0):
        L = np.asarray(sa.ar1_matrix(5, c), np.float64)
        z = np.random.default_rng(10).normal(size=5)
        y = np.zeros(5)
        y[0] = z[0]
        for t in range(1, 5):
            y[t] = c * y[t - 1] + math.sqrt(1 - c * c) * z[t]
        np.testing.assert_allclose(L @ z, y, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.triu(L, 1), 0.0)


def test_coherent_and_qmc_noise_by_their_definitions():
    key, ids = jax.random.key(11), jnp.array([0, 3])
    z = np.asarray(sa.pedestrian_noise(key, ids, 2, 5, 4), np.float64)
    L = np.asarray(sa.ar1_matrix(4, 0.5), np.float64)
    got = sa.sampler_noise("coherent", key, ids, 2, 5, 4, coherence=0.5)
    np.testing.assert_allclose(got, np.einsum("ts,kbsnc->kbtnc", L, z), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(sa.sampler_noise("mc", key, ids, 2, 5, 4), z.astype(np.float32))
    base = sa.sobol_base(5, 8, seed=1)
    assert base.shape == (5, 8) and base.min() > 0 and base.max() < 1
    q = np.asarray(sa.sampler_noise("qmc", key, ids, 2, 5, 4, base), np.float64)
    assert q.shape == (5, 2, 4, 2, 2)
    from scipy.special import ndtr

    # each pedestrian's points are the base shifted by one uniform vector, modulo 1
    for b, w in enumerate((0, 3)):
        for j in range(2):
            s = np.asarray(jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, w), j),
                                              (8,)), np.float64)
            u = np.mod(base + s[None], 1.0)
            np.testing.assert_allclose(ndtr(q[:, b, :, j].reshape(5, 8)), u, atol=2e-5)
    with pytest.raises(ValueError, match="draws no noise"):
        sa.sampler_noise("set", key, ids, 2, 5, 4)
    assert "set" not in sa.NOISE_SAMPLERS and "mc" in sa.NOISE_SAMPLERS


def test_trajectories_pass_every_sampler_option_on():
    """``sample_trajectories`` hands ``base``, ``coherence`` and ``tau`` to the sampler and
    the displacements (the default coherence is 1: one draw per sample)."""
    out = _out(12, B=2, T=4, N=3)
    last = np.ones((2, 3, 2))
    key, ids = jax.random.key(13), jnp.array([1, 4])
    o, lp = _j(out, last)
    base = sa.sobol_base(5, 8, seed=2)
    for sampler, kw in (("qmc", {"base": base}), ("coherent", {"coherence": 0.4}),
                        ("coherent", {})):
        for tau in (1.0, 0.6):
            got = sa.sample_trajectories(key, o, lp, 5, ids, sampler, tau=tau, **kw)
            z = sa.sampler_noise(sampler, key, ids, 3, 5, 4, kw.get("base"),
                                 kw.get("coherence", 1.0))
            want = sa.to_absolute(sa.sample_displacements(None, o, 5, z, tau), lp)
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    one = sa.sampler_noise("coherent", key, ids, 3, 5, 4)
    np.testing.assert_allclose(one, jnp.broadcast_to(one[:, :, :1], one.shape), atol=1e-6)


def test_window_means_with_one_step_and_padded_packed_slots():
    """One future step (``cnt`` = the real slots), and packed rows whose padded slots carry a
    real window's id: a padded slot counts nothing, however its ``seg`` reads."""
    out = _out(14, B=2, T=1, N=3)
    tgt = out[..., :2] + 0.1
    mask = np.array([[1, 0, 1], [1, 1, 0]], float)
    pt = _np_nll(out, tgt)[:, 0]  # [B, N]
    got = lo.nll_per_window(*_j(out, tgt, mask))
    np.testing.assert_allclose(got, [(pt[0, 0] + pt[0, 2]) / 2, (pt[1, 0] + pt[1, 1]) / 2],
                               rtol=1e-5)
    one = np.array([[1, 0, 0], [0, 0, 0]], float)
    np.testing.assert_allclose(lo.nll_per_window(*_j(out, tgt, one)), [pt[0, 0], 0.0],
                               rtol=1e-5)
    seg = np.array([[0, 0, 1], [1, 1, 0]])  # slots (0, 1) and (1, 2) padded, ids 0 and 0
    got = lo.nll_per_window(*_j(out, tgt, mask), jnp.asarray(seg), n_windows=2)
    np.testing.assert_allclose(got, [(pt[0, 0]) / 1, (pt[0, 2] + pt[1, 0] + pt[1, 1]) / 3],
                               rtol=1e-5)
    h = lo.nll_per_window(*(jnp.asarray(x, jnp.bfloat16) for x in (out, tgt, mask)),
                          jnp.asarray(seg), n_windows=2)
    assert h.dtype == jnp.bfloat16
    assert lo.nll_loss(*(jnp.asarray(x, jnp.bfloat16) for x in (out, tgt, mask))).dtype == \
        jnp.bfloat16
    # the batch mean: windows with one real pedestrian count as real ones
    assert float(lo.nll_loss(*_j(out, tgt, one))) == pytest.approx(pt[0, 0], rel=1e-5)
    single = np.array([[1, 0, 0], [1, 1, 0]], float)
    assert float(lo.nll_loss(*_j(out, tgt, single))) == pytest.approx(
        (pt[0, 0] + (pt[1, 0] + pt[1, 1]) / 2) / 2, rel=1e-5)


def test_the_unsquared_mmd_of_a_perfect_sample_is_its_floor():
    """A sample that is the truth (sigma ~ 0): MMD^2 ~ 0, its unsquared form sqrt(0 + 1e-8)."""
    B, T, N = 1, 12, 3
    tgt = np.full((B, T, N, 2), 0.3)  # every pedestrian at the same point: MMD^2 = 0
    out = np.concatenate([tgt, np.full((B, T, N, 2), -30.0), np.zeros((B, T, N, 1))], -1)
    a = _j(out, tgt, np.ones((B, N)))
    un = float(lo.mmd_loss(jax.random.key(0), *a, form="unsquared"))
    assert un == pytest.approx(1e-4, rel=1e-3)


def test_the_default_subset_is_256_pedestrians():
    """Above 256 real pedestrians the MMD draws 256 of them by default (``max_peds``)."""
    B, T, N = 3, 12, 100
    out = _out(15, B=B, T=T, N=N)
    tgt = out[..., :2] + np.random.default_rng(16).normal(0, 0.3, (B, T, N, 2))
    a = _j(out, tgt, np.ones((B, N)))
    key = jax.random.key(2)
    d = float(lo.mmd_loss(key, *a))
    assert d == float(lo.mmd_loss(key, *a, max_peds=256)) != float(lo.mmd_loss(key, *a, 257))
    t, _ = lo.total_loss(key, *a, 1.0)
    t256, _ = lo.total_loss(key, *a, 1.0, max_peds=256)
    assert float(t) == float(t256)


def test_mmd2_with_fractional_weights_small_distances_and_other_scales():
    """Weights that sum below 1, a pooled spread below 1 m^2 and scales of one's own: still
    the numpy estimate (the floors 1e-12 and 1e-6 are floors, not offsets)."""
    rng = np.random.default_rng(17)
    x, y = rng.normal(0, 0.05, (5, 4)), rng.normal(0.02, 0.06, (5, 4))
    w = np.array([0.05, 0.1, 0.0, 0.2, 0.1])
    for scales in ((-2, -1, 0, 1, 2), (0, 1, 2), (-1, 3)):
        got = float(lo.mmd2(*_j(x, y, w), scales=scales))
        assert got == pytest.approx(_np_mmd2(x, y, w, scales), rel=2e-4, abs=1e-7), scales


def test_the_sobol_base_is_scipy_s_scrambled_sequence_in_float32():
    from scipy.stats import qmc

    got = sa.sobol_base(6, 4)  # the default seed, 0
    assert got.dtype == np.float32
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = qmc.Sobol(d=4, scramble=True, seed=0).random(6)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    np.testing.assert_array_equal(got, sa.sobol_base(6, 4, seed=0))
    assert not np.allclose(got, sa.sobol_base(6, 4, seed=1))


def test_saturated_correlation_keeps_the_quadratic_form():
    """|r| >= R_SAFE: the form d0^2 + (d1 - rho d0)^2 cosh^2 r; a residual along the
    correlation (d1 = rho d0) leaves d0^2 = 4 of it, the same as the textbook form."""
    out = np.zeros((1, 1, 1, 5))
    out[..., 2], out[..., 3], out[..., 4] = np.log(0.5), np.log(0.8), 6.0
    rho = np.tanh(6.0)
    tgt = np.array([2 * 0.5, 2 * rho * 0.8])[None, None, None]
    got = float(lo.gaussian_nll(*_j(out, tgt))[0, 0, 0])
    want = 0.5 * 4.0 + math.log(2 * math.pi * 0.5 * 0.8) + 0.5 * math.log(1 - rho * rho)
    assert got == pytest.approx(want, abs=2e-3)


def test_drawn_samples_keep_the_output_dtype():
    out = jnp.asarray(_out(18), jnp.bfloat16)
    assert sa.sample_displacements(jax.random.key(0), out, 2).dtype == jnp.bfloat16
