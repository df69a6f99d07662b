"""The bivariate-Gaussian NLL at saturation (issue 33): finite, never above the analytic
maximum of the log-density, finite gradients; and importing the package starts no backend."""

import math
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.model.losses import LOG_PDF_FLOOR, gaussian_nll

R = (-50.0, -20.0, -9.5, -5.0001, -4.9999, -1.0, 0.0, 0.3, 4.9999, 5.0001, 9.5, 20.0, 50.0)
LOG_SIGMA = tuple(math.log(s) for s in (1e-6, 1e-3, 1.0, 1e3, 1e6))
RESIDUALS = ((0.0, 0.0), (1e-3, -1e-3), (0.5, 0.5), (1.0, -1.0), (30.0, 2.0))


def _grid():
    rows = [(r, lx, ly, dx, dy) for r in R for lx in LOG_SIGMA for ly in LOG_SIGMA[::2]
            for dx, dy in RESIDUALS]
    a = np.array(rows, np.float64)
    out = np.zeros((len(a), 5), np.float32)
    out[:, 0:2] = 0.25  # the mean; the target is mean + residual
    out[:, 2], out[:, 3], out[:, 4] = a[:, 1], a[:, 2], a[:, 0]
    tgt = (out[:, 0:2] + a[:, 3:5]).astype(np.float32)
    return a, out, tgt


@pytest.mark.core
def test_the_nll_is_finite_and_never_below_the_analytic_minimum_at_saturation():
    a, out, tgt = _grid()
    nll = np.asarray(jax.jit(gaussian_nll)(jnp.asarray(out), jnp.asarray(tgt)), np.float64)
    assert np.all(np.isfinite(nll))
    # -log of the density's maximum: log(2 pi) + log sx + log sy + 0.5 log(1 - rho^2), in
    # float64 (log(1 - tanh^2 r) = 2 (log 2 - |r| - log1p(exp(-2|r|))))
    r = np.abs(a[:, 0])
    half_log_one_m = math.log(2.0) - r - np.log1p(np.exp(-2.0 * r))
    floor = math.log(2 * math.pi) + a[:, 1] + a[:, 2] + half_log_one_m
    tol = 1e-5 * np.maximum(1.0, np.abs(floor))
    assert np.all(nll >= np.minimum(floor, -LOG_PDF_FLOOR) - tol), \
        "a log-density above its analytic maximum"
    assert np.all(nll <= -LOG_PDF_FLOOR + 1e-4)  # the reference's pdf floor, 1e-20
    # a zero residual is the maximum itself, wherever it is above the floor
    zero = (a[:, 3] == 0) & (a[:, 4] == 0) & (floor < -LOG_PDF_FLOOR)
    np.testing.assert_allclose(nll[zero], floor[zero], rtol=1e-5, atol=1e-4)


@pytest.mark.core
def test_the_nll_gradients_are_finite_at_saturation():
    _, out, tgt = _grid()
    g = jax.jit(jax.grad(lambda o, t: jnp.sum(gaussian_nll(o, t)), argnums=(0, 1)))(
        jnp.asarray(out), jnp.asarray(tgt))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)


@pytest.mark.core
@pytest.mark.parametrize("r", [0.0, 0.7, -2.0, 4.5])
def test_below_saturation_it_is_the_bivariate_normal_density(r):
    from scipy.stats import multivariate_normal

    sx, sy, rho = 0.3, 1.7, math.tanh(r)
    out = jnp.array([[0.1, -0.2, math.log(sx), math.log(sy), r]], jnp.float32)
    x = [0.1 + 0.5 * sx, -0.2 + sy * (0.5 * rho + 0.01)]  # near the ridge: above the floor
    tgt = jnp.array([x], jnp.float32)
    cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]]
    want = -multivariate_normal([0.1, -0.2], cov).logpdf(x)
    assert want < -LOG_PDF_FLOOR
    np.testing.assert_allclose(float(gaussian_nll(out, tgt)[0]), want, rtol=2e-4)


def test_importing_the_package_starts_no_backend():
    """``runtime`` sets the device count and the compile cache before XLA starts: an import
    must not start it (a module-level jnp call would)."""
    code = ("import kagt_jax, kagt_jax.model, kagt_jax.data, kagt_jax.training, "
            "kagt_jax.evaluation\n"
            "from jax._src import xla_bridge\n"
            "assert not xla_bridge.backends_are_initialized(), 'an import started XLA'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def _mmd2_by_hand(x, y, w):
    """Biased weighted MMD^2 in float64: the pooled set's weighted mean squared distance b0,
    the kernel sum over s = -2..2 of exp(-d^2 / (b0 2^s))."""
    z = np.concatenate([x, y])
    wz = np.concatenate([w, w])
    d2 = ((z[:, None] - z[None]) ** 2).sum(-1)
    b0 = max((d2 * np.outer(wz, wz)).sum() / np.outer(wz, wz).sum(), 1e-6)
    k = sum(np.exp(-d2 / (b0 * 2.0**s)) for s in range(-2, 3))
    wn = w / w.sum()
    M = len(x)
    kxx, kyy, kxy = k[:M, :M], k[M:, M:], k[:M, M:]
    return wn @ kxx @ wn + wn @ kyy @ wn - 2 * wn @ kxy @ wn


@pytest.mark.core
@pytest.mark.parametrize("max_peds", [256, 4])
def test_the_mmd_term_is_the_formula_on_positions(max_peds):
    """``mmd_loss``: MMD^2 between the true future *positions* (cumulative displacements,
    relative to the last observed point, 24-d) and one sample's, against a float64 numpy
    formula on the same noise; with ``max_peds`` below the real pedestrians, on the random
    subset the loss draws (issue 53: dropping a cumsum passed three MMD tests)."""
    from kagt_jax.model.losses import mmd_loss
    from kagt_jax.model.sampling import sample_displacements

    rng = np.random.default_rng(2)
    B, T, N = 2, 12, 4
    target = rng.normal(0.3, 0.1, (B, T, N, 2)).astype(np.float32)
    out = np.concatenate([rng.normal(0.3, 0.1, (B, T, N, 2)), rng.normal(-2.0, 0.2, (B, T, N, 2)),
                          rng.normal(0.0, 0.3, (B, T, N, 1))], -1).astype(np.float32)
    mask = np.ones((B, N), np.float32)
    mask[1, 3] = 0.0
    key = jax.random.key(9)
    got = float(mmd_loss(key, jnp.asarray(out), jnp.asarray(target), jnp.asarray(mask),
                         max_peds=max_peds))
    ks, kc = jax.random.split(key)
    step = np.asarray(sample_displacements(ks, jnp.asarray(out), 1)[0], np.float64)
    flat = lambda a: np.cumsum(a, axis=1).transpose(0, 2, 1, 3).reshape(B * N, T * 2)
    x, y, w = flat(target.astype(np.float64)), flat(step), mask.reshape(-1).astype(np.float64)
    m = min(max_peds, B * N)
    scores = np.where(w > 0, np.asarray(jax.random.uniform(kc, (B * N,))), -1.0)
    idx = np.argsort(-scores, kind="stable")[:m]
    want = _mmd2_by_hand(x[idx], y[idx], w[idx])
    np.testing.assert_allclose(got, want, rtol=2e-4)
    steps_only = _mmd2_by_hand(target.transpose(0, 2, 1, 3).reshape(B * N, -1)[idx], y[idx],
                               w[idx])
    assert abs(steps_only - want) > 0.05 * want  # positions, not steps: the case tells them
