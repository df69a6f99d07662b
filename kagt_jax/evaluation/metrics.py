"""Displacement metrics (READING section 4), vectorised.

Per batch (jit-able): ``pedestrian_errors(pred [K, B, T, N, 2], gt [B, T, N, 2], mask [B, N])``
gives per-pedestrian best-of-K errors and per-window joint sums. Over a split (numpy):
``summarize`` turns the gathered per-pedestrian arrays into ADE/FDE, Var(ADE)/Var(FDE) and
the joint protocol; ``cross_scene_variance`` is Table 1's "Var", ``var_all`` Table 2's VarAll.

``METRICS``: further per-pedestrian metrics, each declared once as ``fn(pred [K, B, T, N, 2],
gt [B, T, N, 2], mask [B, N]) -> [B, N]``; every evaluation (models and baselines) computes
them, a split's value is their mean over its pedestrians, and the tables and ``result.json``
list them. Adding a metric is one ``METRICS.register`` and its test.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from kagt_jax.registry import Registry

METRICS = Registry("metric")
MISS_THRESHOLD_M = 1.0


def miss_rate(pred, gt, mask, threshold: float = MISS_THRESHOLD_M):
    """1.0 where a pedestrian's best-of-K final error exceeds ``threshold`` metres (a miss)."""
    fde = jnp.min(jnp.sqrt(jnp.sum(jnp.square(pred[:, :, -1] - gt[None, :, -1]), axis=-1)),
                  axis=0)  # [B, N]
    return (fde > threshold).astype(pred.dtype) * mask


METRICS.register("miss_rate", miss_rate,
                 label=f"miss rate (share of pedestrians whose best-of-K FDE > "
                       f"{MISS_THRESHOLD_M:g} m)")


def pedestrian_errors(pred, gt, mask):
    """Best-of-K errors for every (window, pedestrian) slot.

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
    for name, e in METRICS.items():
        out[name] = e.fn(pred, gt, mask)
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
    for name in METRICS:
        if name in a:
            out[name] = float(a[name].mean())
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
