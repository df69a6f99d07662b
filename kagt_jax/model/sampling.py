"""Trajectories sampled from the per-step bivariate Gaussians, accumulated from the last
observed position.

Samplers (``SAMPLERS``): ``mc``, the reference's, draws every future step and pedestrian
independently; ``qmc`` spreads a pedestrian's K samples over its 24-d future with a
randomised Sobol set; ``coherent`` correlates a sample's noise across the 12 steps. All three
keep each step's marginal Gaussian (``sampler_noise``).

Evaluation draws its noise per pedestrian (``pedestrian_noise``): pedestrian ``j`` of window
``w`` always gets ``normal(fold_in(fold_in(key, w), j))``, so a test number depends on the
sampling seed only, never on how windows were padded or batched (buckets, batch sizes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from kagt_jax.errors import UserError
from kagt_jax.model import rng
from kagt_jax.model.network import gaussian_params
from kagt_jax.registry import Registry


def pedestrian_noise(key, ids, n: int, k: int, steps: int, slots=None):
    """Standard normals ``[k, B, steps, n, 2]`` for windows ``ids [B]`` (global window
    indices), one independent stream per (window, pedestrian slot). ``slots [B, n]`` (int):
    the number each slot's stream is folded from instead of its index (``Predictor``: the
    caller's pedestrian ids, so that a person keeps its stream wherever it sits)."""

    def one(w, j):
        return rng.normal(jax.random.fold_in(jax.random.fold_in(key, w), j), (k, steps, 2))

    if slots is None:  # each slot's stream is its index
        slots = jnp.broadcast_to(jnp.arange(n), (jnp.shape(ids)[0], n))
    z = jax.vmap(lambda w, js: jax.vmap(lambda j: one(w, j))(js))(ids, slots)
    return z.transpose(2, 0, 3, 1, 4)  # from [B, n, k, T, 2]


def sample_displacements(key, out, k: int, noise=None, tau=1.0):
    """``out [B, T, N, 5]`` -> ``k`` displacement samples ``[k, B, T, N, 2]`` (reparameterised).

    ``noise [k, B, T, N, 2]``: the standard normals to use (else drawn from ``key``).
    ``tau``: the spread scale, every predicted sigma times ``tau`` (1: the model's own
    Gaussians, the paper's protocol; chosen per run on validation by ``calibrate``)."""
    mu, sigma, rho = gaussian_params(out)
    sigma = sigma * tau
    z = rng.normal(key, (k,) + mu.shape, mu.dtype) if noise is None else noise
    dx = sigma[..., 0] * z[..., 0]
    dy = sigma[..., 1] * (rho * z[..., 0] + jnp.sqrt(jnp.maximum(1.0 - rho * rho, 0.0)) * z[..., 1])
    return mu + jnp.stack([dx, dy], axis=-1)


def to_absolute(rel, last_pos):
    """Displacements ``[..., T, N, 2]`` + last observed position ``[..., N, 2]`` -> positions."""
    return last_pos[..., None, :, :] + jnp.cumsum(rel, axis=-3)


def sample_trajectories(key, out, last_pos, k: int, ids=None, sampler: str = "mc", base=None,
                        coherence: float = 1.0, tau=1.0, slots=None):
    """``k`` absolute trajectories ``[k, B, T, N, 2]``; with ``ids [B]`` (window indices) the
    noise is ``sampler_noise`` of ``sampler`` (independent of batching); ``tau`` scales the
    spread (``sample_displacements``). ``slots [B, N]`` (``mc`` only): each pedestrian's
    stream number within its window instead of its index (``pedestrian_noise``)."""
    noise = None
    if slots is not None:
        if sampler != "mc" or ids is None:
            raise ValueError("slots are for the 'mc' sampler with window ids")
        B, T, N, _ = out.shape
        noise = pedestrian_noise(key, ids, N, k, T, slots)
    elif ids is not None:
        B, T, N, _ = out.shape
        noise = sampler_noise(sampler, key, ids, N, k, T, base, coherence)
    elif sampler != "mc":
        raise ValueError("samplers other than 'mc' need window ids")
    return to_absolute(sample_displacements(key, out, k, noise, tau), last_pos)


def mean_trajectory(out, last_pos):
    """The mean-displacement trajectory ``[B, T, N, 2]`` (the K = 1 protocol)."""
    return to_absolute(out[..., 0:2], last_pos)


# ----------------------------------------------------------------------------- samplers

SAMPLERS = Registry("sampler")  # declared below, after their noise functions


def sobol_base(k: int, dims: int, seed: int = 0):
    """``[k, dims]`` points of a scrambled Sobol sequence in (0, 1) (numpy, on the host).

    The same points serve every pedestrian; ``sampler_noise`` shifts them per pedestrian
    (a Cranley-Patterson rotation), so each pedestrian gets its own randomised QMC set."""
    import warnings

    import numpy as np
    from scipy.stats import qmc

    with warnings.catch_warnings():  # K = 20 is not a power of two: balance is approximate
        warnings.simplefilter("ignore")
        pts = qmc.Sobol(d=dims, scramble=True, seed=seed).random(k)
    return np.clip(pts, 1e-7, 1 - 1e-7).astype(np.float32)


def ar1_matrix(steps: int, c: float):
    """``L [steps, steps]`` with ``y = L z`` an AR(1) in time of standard normals ``z``:
    ``y_0 = z_0``, ``y_t = c y_{t-1} + sqrt(1 - c^2) z_t`` (every ``y_t`` stays N(0, 1);
    ``corr(y_s, y_t) = c^|t-s|``)."""
    t = jnp.arange(steps)
    d = t[:, None] - t[None, :]
    w = jnp.where(t[None, :] == 0, 1.0, jnp.sqrt(jnp.maximum(1.0 - c * c, 0.0)))
    return jnp.where(d >= 0, jnp.power(c, jnp.maximum(d, 0)) * w, 0.0)


def sampler_noise(sampler: str, key, ids, n: int, k: int, steps: int, base=None,
                  coherence: float = 1.0):
    """Standard-normal noise ``[k, B, steps, n, 2]`` for ``sample_displacements``.

    ``mc``: independent per step and pedestrian (the reference's; ``pedestrian_noise``).
    ``qmc``: ``base [k, steps * 2]`` Sobol points (``sobol_base``) shifted by a uniform draw
    per (window, pedestrian) modulo 1, through the inverse normal CDF: the K samples of a
    pedestrian cover its 24-d future more evenly than independent draws.
    ``coherent``: ``mc`` noise made an AR(1) across the steps with correlation
    ``coherence`` (1: one draw per sample, the same quantile at every step), so a sample is a
    coherent trajectory; each step's marginal is unchanged.
    """
    return SAMPLERS[sampler].fn(key, ids, n, k, steps, base, coherence)


def _mc_noise(key, ids, n, k, steps, base=None, coherence=1.0):
    return pedestrian_noise(key, ids, n, k, steps)


def _coherent_noise(key, ids, n, k, steps, base=None, coherence=1.0):
    z = pedestrian_noise(key, ids, n, k, steps)
    return jnp.einsum("ts,kbsnc->kbtnc", ar1_matrix(steps, coherence), z)


def _qmc_noise(key, ids, n, k, steps, base=None, coherence=1.0):
    def shift(w, j):
        return jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, w), j),
                                  (steps * 2,))

    s = jax.vmap(lambda w: jax.vmap(lambda j: shift(w, j))(jnp.arange(n)))(ids)  # [B, n, 24]
    u = jnp.mod(jnp.asarray(base)[None, None] + s[:, :, None, :], 1.0)  # [B, n, k, 24]
    u = jnp.clip(u, 1e-7, 1.0 - 1e-7)
    z = jax.scipy.special.ndtri(u).reshape(ids.shape[0], n, k, steps, 2)
    return z.transpose(2, 0, 3, 1, 4)


# The samplers: ``fn(key, ids, n, k, steps, base, coherence) -> noise [k, B, steps, n, 2]``;
# ``result_kwargs``: the keyword arguments every result.json's "samplers" entry is evaluated
# with (None: the top-level numbers, mc); ``needs_base``: draws its points from sobol_base;
# ``learned``: no noise at all, the samples come from a head fitted on the frozen model
# (``set``: kagt_jax.model.sample_set; evaluated as ``evaluate.SampleSetSource``).
SAMPLERS.register("mc", _mc_noise, label="independent per step (the reference's)",
                  result_kwargs=None, needs_base=False, learned=False)
SAMPLERS.register("qmc", _qmc_noise, label="randomised Sobol points over the 24-d future",
                  result_kwargs={}, needs_base=True, learned=False)
SAMPLERS.register("coherent", _coherent_noise,
                  label="noise correlated across the 12 steps (AR(1), coherence)",
                  result_kwargs={"coherence": 1.0}, needs_base=False, learned=False)


def _learned(*_a, **_k):
    raise UserError("the 'set' sampler draws no noise: fit it on a run "
                     "(python bin/forecast.py --fit-set RUN) and evaluate it as a sample set")


SAMPLERS.register("set", _learned, label="a learned set of K tracks per pedestrian, fitted on "
                  "the frozen model for best-of-K (kagt_jax.model.sample_set)",
                  result_kwargs=None, needs_base=False, learned=True)
NOISE_SAMPLERS = tuple(n for n, e in SAMPLERS.items() if not e.learned)
