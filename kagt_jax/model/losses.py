"""Losses: masked bivariate-Gaussian NLL, MMD between true and sampled futures, their sum.

Shapes: ``out [B, T, N, 5]`` raw model outputs, ``target [B, T, N, 2]`` true future
displacements, ``mask [B, N]``. All functions are pure and jit/vmap-able; ``alpha`` may be
traced (vmapped sweeps).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from kagt_jax.model.network import gaussian_params
from kagt_jax.model.sampling import sample_displacements

LOG_PDF_FLOOR = math.log(1e-20)  # the reference clamps the pdf at 1e-20 (a Python float:
# importing the module must not start the XLA backend before ``runtime`` configures it)
# |r| (the pre-tanh correlation) below which the reference's quadratic form is used as it is:
# there 1 - |rho| >= 1 - tanh(5) = 9e-5, far above float32 rounding, so
# d0^2 + d1^2 - 2 rho d0 d1 >= (1 - |rho|)(d0^2 + d1^2) cannot round below 0. Above it the
# form that cannot go negative, d0^2 + (d1 - rho d0)^2 cosh^2(r), with cosh^2 taken at
# min(|r|, COSH_CLIP) (finite, and never larger than the true factor: the value stays at or
# below the true log-density's maximum) and the quadratic capped at QUAD_CAP (the pdf floor
# is far below it), so values and gradients stay finite for every finite input.
R_SAFE = 5.0
COSH_CLIP = 30.0  # cosh^2(30) = 2.9e25
QUAD_CAP = 1e30


def _log_one_minus_tanh2(a):
    """``log(1 - tanh(a)^2) = log sech(a)^2`` for ``a >= 0``, without cancellation."""
    return 2.0 * (math.log(2.0) - a - jnp.log1p(jnp.exp(-2.0 * a)))


def gaussian_nll(out, target):
    """Pointwise ``-log max(pdf, 1e-20)`` of the bivariate Gaussian: ``[B, T, N]``.

    Finite, with finite gradients, for every finite ``out``: ``log(1 - rho^2)`` is computed
    from the raw output ``r`` as ``log sech(r)^2``, and where ``tanh`` saturates (``rho``
    rounds to 1 in float32) the quadratic form is one that cannot cancel below zero
    (``R_SAFE``), so the log-density never exceeds its analytic maximum
    ``-log(2 pi sigma_x sigma_y sqrt(1 - rho^2))``. Below ``R_SAFE`` it is the reference's
    formula, bit for bit (the golden losses do not move).
    """
    mu, sigma, rho = gaussian_params(out)
    a = jnp.abs(out[..., 4])
    log_one_m = _log_one_minus_tanh2(a)  # log(1 - tanh^2)
    d = (target - mu) / sigma
    d0, d1 = d[..., 0], d[..., 1]
    small = a < R_SAFE
    # the reference's form, fed a harmless r where it is not used (no inf * 0 in gradients)
    lom_small = jnp.where(small, log_one_m, 0.0)
    q_small = (d0 ** 2 + d1 ** 2 - 2.0 * rho * d0 * d1) * jnp.exp(-lom_small)
    cosh2 = jnp.exp(-_log_one_minus_tanh2(jnp.minimum(a, COSH_CLIP)))
    q_big = jnp.minimum(d0 ** 2 + jnp.square(d1 - rho * d0) * cosh2, QUAD_CAP)
    q = jnp.where(small, q_small, q_big)
    log_pdf = (-0.5 * q - math.log(2.0 * math.pi) - out[..., 2] - out[..., 3]
               - 0.5 * log_one_m)
    return -jnp.maximum(log_pdf, LOG_PDF_FLOOR)


def nll_per_window(out, target, mask, seg=None, n_windows: int | None = None):
    """Mean NLL over the steps and real pedestrians of each window: ``[B]`` (0 for fillers).

    Packed rows (``seg [B, N]``, each slot's window ``0 .. n_windows-1``, ``-1`` empty):
    ``[n_windows]``, the windows' means wherever their slots are."""
    pt = gaussian_nll(out, target) * mask[:, None, :]
    if seg is not None:
        oh = jax.nn.one_hot(seg, n_windows, dtype=out.dtype) * mask[..., None]  # [B, N, K]
        cnt = jnp.sum(oh, axis=(0, 1)) * out.shape[1]
        return jnp.einsum("bn,bnk->k", jnp.sum(pt, axis=1), oh) / jnp.maximum(cnt, 1.0)
    cnt = jnp.sum(mask, axis=-1) * out.shape[1]
    return jnp.sum(pt, axis=(1, 2)) / jnp.maximum(cnt, 1.0)


def nll_loss(out, target, mask):
    """NLL averaged per window, then over the real windows of the batch."""
    wm = (jnp.sum(mask, axis=-1) > 0).astype(out.dtype)
    return jnp.sum(nll_per_window(out, target, mask)) / jnp.maximum(jnp.sum(wm), 1.0)


def multiscale_kernel(d2, b0, scales=(-2, -1, 0, 1, 2)):
    """``sum_k exp(-d2 / (b0 * 2^k))`` over consecutive integer ``scales``.

    One ``exp`` for the widest scale, the narrower ones by repeated squaring
    (``exp(-d2 / (b0 2^(k-1))) = exp(-d2 / (b0 2^k))^2``): the same kernel to float32
    rounding (relative 2e-6 at the narrowest scale) at a fifth of the transcendental work,
    which on the CPU was most of the MMD's cost (docs/decisions.md, "Throughput").
    """
    s = sorted(scales)
    if s != list(range(s[0], s[-1] + 1)):
        return sum(jnp.exp(-d2 / (b0 * 2.0**k)) for k in scales)
    e = jnp.exp(-d2 / (b0 * 2.0 ** s[-1]))
    total = e
    for _ in s[:-1]:
        e = e * e
        total = total + e
    return total


def mmd2(x, y, w, scales=(-2, -1, 0, 1, 2)):
    """Biased MMD^2 between weighted sets ``x, y [M, D]`` (weights ``w [M]``, shared).

    Kernel: ``sum_k exp(-||a - b||^2 / (b0 * 2^k))`` with ``b0`` the weighted mean pairwise
    squared distance of the pooled set (no gradient through ``b0``). Zero when ``x == y``.
    """
    z = jnp.concatenate([x, y], axis=0)
    wz = jnp.concatenate([w, w], axis=0)
    sq = jnp.sum(z * z, axis=-1)
    d2 = jnp.maximum(sq[:, None] + sq[None, :] - 2.0 * z @ z.T, 0.0)
    ww = wz[:, None] * wz[None, :]
    b0 = jax.lax.stop_gradient(jnp.sum(d2 * ww) / jnp.maximum(jnp.sum(ww), 1e-12))
    b0 = jnp.maximum(b0, 1e-6)
    wn = w / jnp.maximum(jnp.sum(w), 1e-12)
    # wn Kxx wn + wn Kyy wn - 2 wn Kxy wn as one quadratic form c^T K c, c = [wn, -wn]: XLA
    # fuses it into one pass over K, and its gradient is 3.7x cheaper on the CPU than that
    # of the three blocks (docs/decisions.md, "Throughput").
    c = jnp.concatenate([wn, -wn], axis=0)
    return jnp.sum(c[:, None] * multiscale_kernel(d2, b0, scales) * c[None, :])


def mmd_loss(key, out, target, mask, max_peds: int = 256, form: str = "squared"):
    """MMD^2 between true futures and one reparameterised sample per real pedestrian.

    ``form = "unsquared"``: ``sqrt(MMD^2 + 1e-8)``, the discrepancy itself (the paper's
    ``L_mmd = max_f E_x f(x) - E_y f(y)``), whose gradient does not vanish as the two sets
    approach each other the way MMD^2's does.

    Futures are the 12 positions relative to the last observed one (24-d). When the batch
    has more than ``max_peds`` pedestrian slots, a random subset of the real ones is used
    (``top_k`` of random scores), so the shapes stay fixed.
    """
    ks, kc = jax.random.split(key)
    B, T, N, _ = target.shape
    x = jnp.cumsum(target, axis=1).transpose(0, 2, 1, 3).reshape(B * N, T * 2)
    y = jnp.cumsum(sample_displacements(ks, out, 1)[0], axis=1)
    y = y.transpose(0, 2, 1, 3).reshape(B * N, T * 2)
    w = mask.reshape(B * N)
    m = min(max_peds, B * N)
    scores = jnp.where(w > 0, jax.random.uniform(kc, (B * N,)), -1.0)
    _, idx = jax.lax.top_k(scores, m)
    d2 = mmd2(x[idx], y[idx], w[idx])
    if form == "unsquared":
        return jnp.sqrt(jnp.maximum(d2, 0.0) + 1e-8)
    return d2


def total_loss(key, out, target, mask, alpha, max_peds: int = 256, form: str = "squared"):
    """``L = NLL + alpha * MMD^2`` (or ``* MMD``, ``form``); returns ``(L, (nll, mmd))``."""
    nll = nll_loss(out, target, mask)
    mmd = mmd_loss(key, out, target, mask, max_peds, form)
    return nll + alpha * mmd, (nll, mmd)
