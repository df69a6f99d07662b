"""The training objective, written once: what every update differentiates and validation sums.

``objective(apply_fn, params, batch_stats, pos, rel, mask, obs_len, key, alpha, train_cfg)``
runs the model in training mode on a (micro-)batch (``pos, rel [B, T, N, 2]``, ``mask
[B, N]``; packed rows with ``seg [B, N]`` and ``n_windows``) and returns ``(loss, (batch_stats,
nll, mmd))`` for ``jax.value_and_grad(..., has_aux=True)``:

- ``reduce="mean"`` (a whole batch, ``steps.make_step``): ``L = NLL + alpha * MMD``, the NLL
  averaged per window and then over the real windows (``losses.total_loss``);
- ``reduce="sum"`` (a micro-batch of an ``iid`` update, plain or packed: ``steps.make_micro``,
  ``packed.make_packed_chunk``): ``sum_w NLL_w + alpha * real * MMD``, sums that the update
  adds over its micro-batches and divides by its ``real`` windows once.

``mmd=False`` leaves the MMD term out of the program (its metric NaN). ``window_nll_sum`` is
the validation's number, the same window NLL in evaluation mode.
"""

from __future__ import annotations

import jax.numpy as jnp

from kagt_jax.model.losses import mmd_loss, nll_loss, nll_per_window
from kagt_jax.model.network import forward


def window_nll_sum(out, target, mask, seg=None, n_windows: int | None = None):
    """The sum over real windows of the window NLL (``losses.nll_per_window``)."""
    return jnp.sum(nll_per_window(out, target, mask, seg, n_windows))


def objective(apply_fn, params, batch_stats, pos, rel, mask, obs_len: int, key, alpha,
              train_cfg, *, mmd: bool = True, reduce: str = "mean", real=None, seg=None,
              n_windows: int | None = None, bn_weights=None):
    """``(loss, (batch_stats, nll, mmd))`` of one (micro-)batch; see the module docstring.
    ``real``: the micro-batch's real windows (``reduce="sum"``); ``bn_weights``: the
    BatchNorm's per-window weights of an ``iid`` update."""
    out, upd = forward(apply_fn, {"params": params, "batch_stats": batch_stats}, pos, rel,
                       mask, obs_len, train=True, mutable=["batch_stats"],
                       bn_weights=bn_weights, seg=seg)
    target = rel[:, obs_len:]
    if reduce == "mean":
        nll = nll_loss(out, target, mask)
    elif reduce == "sum":
        nll = window_nll_sum(out, target, mask, seg, n_windows)
    else:
        raise ValueError(f"reduce must be 'mean' or 'sum' (got {reduce!r})")
    if not mmd:
        return nll, (upd["batch_stats"], nll, jnp.float32(jnp.nan))
    mm = mmd_loss(key, out, target, mask, train_cfg.mmd_max, train_cfg.mmd_form)
    if reduce == "sum":
        mm = mm * real
    return nll + alpha * mm, (upd["batch_stats"], nll, mm)
