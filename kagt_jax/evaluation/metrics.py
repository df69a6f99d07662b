"""Displacement and field metrics (READING section 4), vectorised.

Per batch (jit-able): ``pedestrian_errors(pred [K, B, T, N, 2], gt [B, T, N, 2], mask [B, N],
mean [B, T, N, 2])`` gives per-pedestrian best-of-K errors, per-window joint sums and every
registered metric. Over a split (numpy): ``summarize`` turns the gathered per-pedestrian
arrays into ADE/FDE, Var(ADE)/Var(FDE) and the joint protocol; ``cross_scene_variance`` is
Table 1's "Var", ``var_all`` Table 2's VarAll.

``METRICS``: further per-pedestrian metrics, each declared once as ``fn(pred [K, B, T, N, 2],
gt [B, T, N, 2], mask [B, N], mean [B, T, N, 2]) -> [B, N]`` (``mean``: the K = 1
prediction; a deterministic baseline's only one). Every evaluation (models and baselines)
computes them; a split's value is the mean over its pedestrians of the finite values (a
metric may be undefined for a pedestrian: NaN, e.g. TCC of a walker that stands still in
x); the tables and ``result.json`` list them. Adding a metric is one ``METRICS.register``
and its test. ``kde_nll`` is computed separately from its own large draw
(``kde_nll_per_ped``, ``evaluate(..., kde_samples=)``).

Definitions (docs/decisions.md, "Field metrics"): a collision is two pedestrians within
``COLLISION_M`` = 0.2 m (two 0.1 m radii, TrajNet++). ``col1``/``col2`` are TrajNet++'s
Col-I (against the other pedestrians' *predictions*, the same sample) and Col-II (against
their *ground truth*) on every segment between predicted steps, checked at its ends and its
midpoint; ``_k1`` on the K = 1 prediction, without the suffix the mean rate over the K
samples. ``col`` is EigenTrajectory's COL: the share of samples in which the pedestrian comes
within 0.2 m of another's prediction at a predicted step. ``tcc``: for the best sample by
FDE, the Pearson correlation of predicted and true x over the steps, and of y, averaged.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.registry import Registry

METRICS = Registry("metric")
MISS_THRESHOLD_M = 1.0
COLLISION_M = 0.2  # two pedestrians of radius 0.1 m touch (TrajNet++, EigenTrajectory)
KDE_LOG_FLOOR = -20.0  # each step's log-density is clipped here (Trajectron++)
KDE_COV_FLOOR = 1e-6  # m^2 added to the KDE bandwidth (a spread of identical samples is 0)
KDE_LABEL = "KDE-NLL (nats, Gaussian KDE over the samples, log-density clipped at -20)"


def miss_rate(pred, gt, mask, mean=None, threshold: float = MISS_THRESHOLD_M):
    """1.0 where a pedestrian's best-of-K final error exceeds ``threshold`` metres (a miss)."""
    fde = jnp.min(jnp.sqrt(jnp.sum(jnp.square(pred[:, :, -1] - gt[None, :, -1]), axis=-1)),
                  axis=0)  # [B, N]
    return (fde > threshold).astype(pred.dtype) * mask


METRICS.register("miss_rate", miss_rate, by_default=True,
                 label=f"miss rate (share of pedestrians whose best-of-K FDE > "
                       f"{MISS_THRESHOLD_M:g} m)")


def _midpoints(x):
    """``[..., T, N, 2]`` -> ``[..., 2T - 1, N, 2]``: the steps and each segment's midpoint."""
    mid = 0.5 * (x[..., 1:, :, :] + x[..., :-1, :, :])
    T = x.shape[-3]
    both = jnp.stack([x[..., :-1, :, :], mid], axis=-3)  # [..., T-1, 2, N, 2]
    both = both.reshape(*x.shape[:-3], 2 * (T - 1), *x.shape[-2:])
    return jnp.concatenate([both, x[..., -1:, :, :]], axis=-3)


def _collides(a, b, mask, threshold: float = COLLISION_M):
    """``a [..., T, N, 2]`` against ``b [..., T, N, 2]``: ``[..., N]`` 1.0 where pedestrian
    i of ``a`` comes within ``threshold`` of another real pedestrian j != i of ``b``.
    The steps are moved to the minor axis first (``[..., N, 2, T]``): the same distances and
    minimum, but XLA's CPU reduction over a minor axis ran several times faster than over
    ``T`` in the middle (univ's test split: the collision metrics were most of ``bin/eval.py``)."""
    at, bt = jnp.moveaxis(a, -3, -1), jnp.moveaxis(b, -3, -1)  # [..., N, 2, T]
    d = jnp.sqrt(jnp.sum(jnp.square(at[..., :, None, :, :] - bt[..., None, :, :, :]), -2))
    near = jnp.min(d, axis=-1) <= threshold  # [..., N, N]
    other = (mask[..., None, :] > 0) & ~jnp.eye(a.shape[-2], dtype=bool)
    return jnp.any(near & other, axis=-1).astype(a.dtype)


def col1(pred, gt, mask, mean=None):
    """Col-I, mean over the K samples: sample k of pedestrian i against sample k of the
    others, segments checked at their midpoints."""
    p = _midpoints(pred)
    return jnp.mean(_collides(p, p, mask[None]), axis=0) * mask


def col1_k1(pred, gt, mask, mean):
    p = _midpoints(mean)
    return _collides(p, p, mask) * mask


def col2(pred, gt, mask, mean=None):
    """Col-II, mean over the K samples: pedestrian i's sample k against the others' ground
    truth."""
    p = _midpoints(pred)
    g = jnp.broadcast_to(_midpoints(gt)[None], p.shape)
    return jnp.mean(_collides(p, g, mask[None]), axis=0) * mask


def col2_k1(pred, gt, mask, mean):
    return _collides(_midpoints(mean), _midpoints(gt), mask) * mask


def col(pred, gt, mask, mean=None):
    """EigenTrajectory's COL: share of the K samples in which the pedestrian comes within
    0.2 m of another pedestrian's prediction (same sample) at a predicted step."""
    return jnp.mean(_collides(pred, pred, mask[None]), axis=0) * mask


def tcc(pred, gt, mask, mean=None):
    """Temporal correlation coefficient of the best sample by FDE: Pearson's r of predicted
    and true x over the steps, and of y, averaged; NaN where the truth or the prediction is
    constant in both axes (an axis that is constant is left out)."""
    fde_k = jnp.sum(jnp.square(pred[:, :, -1] - gt[None, :, -1]), axis=-1)  # [K, B, N]
    best = jnp.argmin(fde_k, axis=0)  # [B, N]
    b = jnp.take_along_axis(pred, best[None, :, None, :, None], axis=0)[0]  # [B, T, N, 2]
    pc = b - jnp.mean(b, axis=1, keepdims=True)
    gc = gt - jnp.mean(gt, axis=1, keepdims=True)
    cov = jnp.sum(pc * gc, axis=1)  # [B, N, 2]
    vp, vg = jnp.sum(pc * pc, axis=1), jnp.sum(gc * gc, axis=1)
    ok = (vp > 1e-12) & (vg > 1e-12)
    r = jnp.where(ok, cov / jnp.sqrt(jnp.where(ok, vp * vg, 1.0)), 0.0)
    n = jnp.sum(ok, axis=-1)
    out = jnp.where(n > 0, jnp.sum(r, axis=-1) / jnp.maximum(n, 1), jnp.nan)
    return jnp.where(mask > 0, out, 0.0)


# ``by_default``: part of ``bin/eval.py --metrics default``. The collision rates over the K
# samples cost O(K T N^2) per window, most of a whole evaluation's time
# (bench/eval_speed.py measures it), so they are asked for by name or with ``--metrics all``
# (the committed results have them).
for _name, _fn, _label, _default in (
        ("col1", col1, "Col-I (share of samples colliding with the predicted neighbours)", False),
        ("col1_k1", col1_k1, "Col-I, K = 1 (the mean prediction)", True),
        ("col2", col2, "Col-II (share of samples colliding with the true neighbours)", False),
        ("col2_k1", col2_k1, "Col-II, K = 1 (the mean prediction)", True),
        ("col", col, "COL (EigenTrajectory: share of samples within 0.2 m of another's)", False),
        ("tcc", tcc, "TCC (Pearson r of the best-FDE sample and the truth, x and y)", True)):
    METRICS.register(_name, _fn, label=_label, by_default=_default)


def default_metrics() -> tuple[str, ...]:
    """The metrics ``bin/eval.py --metrics default`` computes (``by_default``, in order)."""
    return tuple(n for n in METRICS if METRICS[n].params.get("by_default", True))


def kde_nll_per_ped(samples, gt, mask):
    """KDE-NLL ``[B, N]`` (Trajectron++): for each pedestrian and future step, a 2-D Gaussian
    KDE over ``samples [S, B, T, N, 2]`` (Scott's bandwidth ``S^(-1/6)`` times the samples'
    covariance, plus ``KDE_COV_FLOOR`` m^2 so identical samples stay a proper density), the
    log-density of the truth clipped at ``KDE_LOG_FLOOR``, negated and averaged over steps."""
    S = samples.shape[0]
    mu = jnp.mean(samples, axis=0)
    c = samples - mu[None]
    sxx = jnp.sum(c[..., 0] ** 2, 0) / max(S - 1, 1)
    syy = jnp.sum(c[..., 1] ** 2, 0) / max(S - 1, 1)
    sxy = jnp.sum(c[..., 0] * c[..., 1], 0) / max(S - 1, 1)
    f2 = S ** (-1.0 / 3.0)  # (S^(-1/(d+4)))^2, d = 2
    a, b, d = sxx * f2 + KDE_COV_FLOOR, sxy * f2, syy * f2 + KDE_COV_FLOOR
    det = a * d - b * b
    r = gt[None] - samples  # [S, B, T, N, 2]
    quad = (d * r[..., 0] ** 2 - 2 * b * r[..., 0] * r[..., 1] + a * r[..., 1] ** 2) / det
    logp = (jax.scipy.special.logsumexp(-0.5 * quad, axis=0) - math.log(S)
            - math.log(2 * math.pi) - 0.5 * jnp.log(det))  # [B, T, N]
    return -jnp.mean(jnp.maximum(logp, KDE_LOG_FLOOR), axis=1) * mask


def pedestrian_errors(pred, gt, mask, mean=None, metrics=None):
    """Best-of-K errors for every (window, pedestrian) slot.

    ``mean [B, T, N, 2]``: the K = 1 prediction (default ``pred[0]``); ``metrics``: the
    names of ``METRICS`` to compute (default all).

    Returns a dict of ``[B, N]`` arrays: ``ade`` (min over K of the mean L2 error), ``fde``
    (min over K of the final error, chosen independently, as the reference does),
    ``sq`` (mean over steps of the squared pointwise errors of the best-ADE sample) and
    ``fde_sq``; and ``[B]`` arrays ``joint_ade`` / ``joint_fde``: per window, the minimum
    over K of the *sum* over its pedestrians (Social-GAN's evaluate_helper). Padding is zero.
    """
    err = jnp.sqrt(jnp.sum(jnp.square(pred - gt[None]), axis=-1))  # [K, B, T, N]
    ade_k = jnp.mean(err, axis=2)  # [K, B, N]
    fde_k = err[:, :, -1]
    best = jnp.argmin(ade_k, axis=0)  # [B, N]
    sq_k = jnp.mean(jnp.square(err), axis=2)
    sq = jnp.take_along_axis(sq_k, best[None], axis=0)[0]
    fde = jnp.min(fde_k, axis=0)
    out = {
        "ade": jnp.min(ade_k, axis=0) * mask,
        "fde": fde * mask,
        "sq": sq * mask,
        "fde_sq": jnp.square(fde) * mask,
        "joint_ade": jnp.min(jnp.sum(ade_k * mask, axis=-1), axis=0),
        "joint_fde": jnp.min(jnp.sum(fde_k * mask, axis=-1), axis=0),
    }
    mean = pred[0] if mean is None else mean
    for name in METRICS if metrics is None else metrics:
        out[name] = METRICS[name].fn(pred, gt, mask, mean)
    return out


def gather_real(batch_out: dict, mask: np.ndarray, acc: dict) -> None:
    """Append a batch's real pedestrians (and real windows) to ``acc`` (lists of numpy arrays)."""
    m = np.asarray(mask) > 0
    wm = m.any(axis=1)
    for k, v in batch_out.items():
        v = np.asarray(v)
        acc.setdefault(k, []).append(v[m] if v.ndim == 2 else v[wm])


def summarize(per_ped: dict) -> dict:
    """Split-level numbers from concatenated per-pedestrian arrays.

    ``var_ade = sqrt(mean((e - ADE)^2))`` over every step of every pedestrian's best sample,
    computed as ``sqrt(mean(e^2) - ADE^2)``; ``var_fde`` likewise over the final errors.
    """
    a = per_ped
    n = len(a["ade"])
    ade = float(a["ade"].mean())
    fde = float(a["fde"].mean())
    out = {
        "ade": ade,
        "fde": fde,
        "var_ade": float(np.sqrt(max(a["sq"].mean() - ade * ade, 0.0))),
        "var_fde": float(np.sqrt(max(a["fde_sq"].mean() - fde * fde, 0.0))),
        "n_peds": n,
    }
    for name in (*METRICS, "kde_nll"):
        if name in a:
            v = a[name][np.isfinite(a[name])]
            out[name] = float(v.mean()) if len(v) else float("nan")
    if "joint_ade" in a:
        out["joint_ade"] = float(a["joint_ade"].sum() / n)
        out["joint_fde"] = float(a["joint_fde"].sum() / n)
        out["n_windows"] = len(a["joint_ade"])
    return out


def cross_scene_variance(values) -> float:
    """Table 1's "Var": the population variance of the per-scene values."""
    return float(np.var(np.asarray(values, dtype=np.float64)))


def var_all(per_ped_list: list[dict]) -> dict:
    """Table 2's VarAll: Var(ADE)/Var(FDE) over the pooled pedestrians of several splits."""
    keys = ("ade", "fde", "sq", "fde_sq")
    pooled = {k: np.concatenate([np.asarray(p[k], np.float64) for p in per_ped_list])
              for k in keys}
    s = summarize(pooled)
    return {"ade": s["var_ade"], "fde": s["var_fde"]}
