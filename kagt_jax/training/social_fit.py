"""Fitting the social set decoder (``SetConfig.social > 0``) on a frozen trained run: the
learned set's fit (``kagt_jax.training.sample_set``) on whole windows instead of single
pedestrians, so that each pedestrian's head can attend to the others of its window
(``kagt_jax.model.social_set``) and the joint (scene-level) best-of-K enters the loss.

``extract_windows`` runs the frozen model once over a split (in ``copies`` versions, as the
per-pedestrian fit does) and keeps, per eval bucket of ``n`` pedestrian slots, the windows'
head inputs ``feats [W, n, F]``, futures ``gt [W, n, T', 2]`` (each in its pedestrian's own
frame), last steps ``v [W, n, 2]``, offset scales ``s [W, n]``, ``mask [W, n]`` and pair
geometry ``geom [W, n, n, 6]`` (``sample_set.scene_geometry``). ``fit_windows`` trains the
head with Adam (a cosine schedule) on batches of about ``SetConfig.batch`` pedestrian slots
from one bucket at a time: the loss of a batch is the mean over its real pedestrians of
``set_loss`` plus ``joint_weight`` times the mean over its windows of the relaxed best-of-K
of the window's mean error (sample k of every pedestrian taken as one scene). After each
epoch the val split's per-agent best-of-K ADE is measured; the epoch of the lowest is kept,
as in the per-pedestrian fit. Never a test split.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from kagt_jax.model.rng import stream
from kagt_jax.model.sample_set import (
    SetConfig,
    cv_plus,
    head_net,
    set_loss,
)
from kagt_jax.training.set_arrays import best_of_k, extracted_batches, feature_norm


def extract_windows(model_cfg, variables, split, data_cfg, copies: int = 1, seed: int = 0,
                    speed_norm: bool = False, copy_speed: float = 1.0) -> dict:
    """``{n: {"feats", "gt", "v", "s", "mask", "geom"}}`` per bucket size ``n`` (module
    docstring); the transformed copies draw from the per-pedestrian fit's stream."""
    acc: dict = {}
    for n_pad, got in extracted_batches(model_cfg, variables, split, data_cfg, copies, seed,
                                        speed_norm, copy_speed, geometry=True):
        d = acc.setdefault(n_pad, {name: [] for name in got})
        for name, x in got.items():
            d[name].append(x)
    return {n: {k: np.concatenate(v) for k, v in d.items()} for n, d in sorted(acc.items())}


def window_loss(tracks, gt, mask, cfg: SetConfig):
    """The social fit's loss of agent-frame ``tracks [W, n, K, T', 2]`` against ``gt [W, n,
    T', 2]``: the mean over real pedestrians of ``set_loss`` plus ``cfg.joint_weight`` times
    the mean over windows (with one real pedestrian or more) of the relaxed best-of-K of the
    window's mean error (``set_loss``'s per-sample error, ADE + ``fde_weight`` FDE)."""
    per = set_loss(tracks, gt, cfg)  # [W, n]
    n = jnp.sum(mask, -1)  # [W]
    agent = jnp.sum(per * mask) / jnp.maximum(jnp.sum(mask), 1.0)
    if not cfg.joint_weight:
        return agent
    d = jnp.sqrt(jnp.sum(jnp.square(tracks - gt[..., None, :, :]), -1) + 1e-12)
    err = jnp.mean(d, -1) + cfg.fde_weight * d[..., -1]  # [W, n, K]
    scene = jnp.sum(err * mask[..., None], 1) / jnp.maximum(n, 1.0)[:, None]  # [W, K]
    wta = (1.0 - cfg.relax) * jnp.min(scene, -1) + cfg.relax * jnp.mean(scene, -1)
    real = n > 0
    joint = jnp.sum(jnp.where(real, wta, 0.0)) / jnp.maximum(jnp.sum(real), 1.0)
    return agent + cfg.joint_weight * joint


def _batches(data: dict, batch: int, rng) -> list:
    """``(n, index array)`` batches of about ``batch`` slots, each from one bucket, every
    window once, in a random order; the last of a bucket padded with -1."""
    out = []
    for n, d in data.items():
        wb = max(1, batch // n)
        perm = rng.permutation(len(d["mask"]))
        for i in range(0, len(perm), wb):
            chunk = perm[i:i + wb]
            out.append((n, np.pad(chunk, (0, wb - len(chunk)), constant_values=-1)))
    return [out[i] for i in rng.permutation(len(out))]


def _take(d: dict, idx) -> dict:
    """The windows ``idx`` of a bucket (-1: an empty window, mask 0)."""
    got = {k: v[np.maximum(idx, 0)] for k, v in d.items()}
    got["mask"] = got["mask"] * (idx >= 0)[:, None]
    return got


def fit_windows(train: dict, val: dict, set_cfg: SetConfig, log=print):
    """Fit the social head (module docstring): ``(set_vars, report)`` as
    ``sample_set.fit_arrays`` returns them."""
    real = np.concatenate([d["feats"][d["mask"] > 0] for d in train.values()])
    mean, std = feature_norm(real)
    n0, d0 = next(iter(train.items()))
    T = d0["gt"].shape[2]
    net = head_net(set_cfg, T)
    params = net.init(stream(set_cfg.seed, "set_fit"), d0["feats"][:1], mean, std, None,
                      (d0["geom"][:1], d0["mask"][:1]))["params"]
    rng = np.random.default_rng(set_cfg.seed)
    steps = len(_batches(train, set_cfg.batch, np.random.default_rng(0)))
    tx = optax.adam(optax.cosine_decay_schedule(set_cfg.lr, steps * set_cfg.epochs))
    opt = tx.init(params)

    def tracks_of(p, b):
        off = net.apply({"params": p}, b["feats"], mean, std, None, (b["geom"], b["mask"]))
        return cv_plus(off * b["s"][..., None, None, None], b["v"])  # [W, n, K, T', 2]

    @jax.jit
    def update(p, opt, b):
        lv, g = jax.value_and_grad(lambda p: window_loss(tracks_of(p, b), b["gt"], b["mask"],
                                                         set_cfg))(p)
        upd, opt = tx.update(g, opt, p)
        return optax.apply_updates(p, upd), opt, lv

    @jax.jit
    def score(p, b):
        tr = tracks_of(p, b)
        W, n = b["mask"].shape
        tr, gt = tr.reshape((W * n,) + tr.shape[2:]), b["gt"].reshape(W * n, T, 2)
        a, f = best_of_k(tr, gt, set_cfg.k)
        a0 = jnp.mean(jnp.sqrt(jnp.sum(jnp.square(tr[:, 0] - gt), -1)), -1)
        m = b["mask"].reshape(-1)
        return jnp.stack([jnp.sum(a * m), jnp.sum(f * m), jnp.sum(a0 * m), jnp.sum(m)])

    val_batches = _batches(val, 1024, np.random.default_rng(0))
    history, best = [], (np.inf, 0, None)
    t0 = time.time()
    for epoch in range(set_cfg.epochs):
        losses = []
        for n, idx in _batches(train, set_cfg.batch, rng):
            params, opt, lv = update(params, opt, _take(train[n], idx))
            losses.append(lv)
        tot = sum(np.asarray(jax.device_get(score(params, _take(val[n], idx))))
                  for n, idx in val_batches)
        ade, fde, ade0 = (float(tot[i] / tot[3]) for i in range(3))
        history.append({"epoch": epoch, "train_loss": float(np.mean(jax.device_get(losses))),
                        "val_ade": ade, "val_fde": fde, "val_ade_k1": ade0})
        if ade < best[0]:
            best = (ade, epoch, jax.device_get(params))
        if log and (epoch % 10 == 9 or epoch == set_cfg.epochs - 1):
            log(f"  epoch {epoch + 1}: train {history[-1]['train_loss']:.4f}, val best-of-"
                f"{set_cfg.k} ADE {ade:.4f} FDE {fde:.4f} ({time.time() - t0:.0f} s)")
    set_vars = {"params": best[2], "mean": mean, "std": std}
    n_train = int(sum(d["mask"].sum() for d in train.values()))
    n_val = int(sum(d["mask"].sum() for d in val.values()))
    report = {"config": dataclasses.asdict(set_cfg), "best_epoch": best[1], "val_ade": best[0],
              "val_fde": history[best[1]]["val_fde"],
              "val_ade_k1": history[best[1]]["val_ade_k1"], "history": history,
              "n_train": n_train, "n_val": n_val}
    return set_vars, report


__all__ = ["extract_windows", "fit_windows", "window_loss"]
