"""The training micro-batch of packed rows (``train.packing = "rows"``).

``kagt_jax.data.packing`` lays an ``iid`` update's windows out as ``PackedChunk`` s (rows of
``S`` slots holding several windows each). Here:

- ``gather_packed(data, chunk) -> (pos, rel [R, 20, S, 2], mask [R, S], seg [R, S])``: the
  chunk's slots gathered from the split on the device (``seg``: the slot's window ``0 .. K-1``,
  ``-1`` empty);
- ``make_packed_chunk(cfg, mmd)``: ``chunk(acc, state, data, c, alpha, loss_root, ci) -> acc``,
  the packed twin of ``steps.make_micro``'s ``chunk`` (the same sums: window NLLs, the MMD
  weighted by the chunk's windows, the running-statistics contributions). The trainer calls
  it once per micro-batch (``steps.StepPrograms``); one call per update, the chunks in a
  ``fori_loop``, measured slower on this CPU (``bench/fused_update.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from kagt_jax.config import Config
from kagt_jax.data.packing import PackedChunk
from kagt_jax.training.augment import augment
from kagt_jax.training.objective import objective
from kagt_jax.training.step_metrics import StepMetrics


def gather_packed(data, c: PackedChunk):
    """A packed chunk's slots from ``data`` (``steps.DeviceSplit``); see the module docstring."""
    sw = jnp.maximum(c.slot_w, 0)
    win = c.idx[sw]
    ok = (c.slot_w >= 0) & (win >= 0)
    gw = jnp.where(ok, win, 0)
    gp = jnp.where(ok, c.slot_p, 0)
    okf = ok.astype(data.mask.dtype)
    pick = lambda a: jnp.transpose(a[gw, :, gp], (0, 2, 1, 3)) * okf[:, None, :, None]
    return pick(data.pos), pick(data.rel), data.mask[gw, gp] * okf, jnp.where(ok, c.slot_w, -1)


def make_packed_chunk(cfg: Config, mmd: bool = True):
    """``chunk(acc, state, data, c, alpha, loss_root, ci) -> acc`` (see the module docstring)."""
    obs_len, t = cfg.data.obs_len, cfg.train

    def chunk(acc, state, data, c, alpha, loss_root, ci):
        pos, rel, mask, seg = gather_packed(data, c)
        k = c.idx.shape[0]
        key = jax.random.fold_in(jax.random.fold_in(loss_root, state.step), ci)
        pos, rel = augment(key, pos, rel, t.augment_rotate, t.augment_speed, t.augment_flip,
                           seg=seg, n_windows=k)
        real = jnp.sum((c.idx >= 0).astype(jnp.float32))

        loss_fn = lambda params: objective(
            state.apply_fn, params, state.batch_stats, pos, rel, mask, obs_len, key, alpha, t,
            mmd=mmd, reduce="sum", real=real, seg=seg, n_windows=k, bn_weights=c.ema_w)
        (loss, (bs, nll, mm)), g = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        new = {"grad": g, "batch_stats": bs, "metrics": StepMetrics(loss, nll, mm)}
        return jax.tree_util.tree_map(jnp.add, acc, new)

    return chunk
