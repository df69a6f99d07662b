"""Fitting the learned sample set (``kagt_jax.model.sample_set``) on a frozen trained run.

``fit_sample_set(run_folder, set_cfg)``: the run's model (its best variables) is run once in
eval mode over its scene's training split (in ``copies`` versions: as recorded, then each
window rotated by a random angle and mirrored with probability 1/2, the same transform for
all its pedestrians and steps) and its validation split; every real pedestrian's head inputs
and its future in its own frame are kept as flat arrays ``[P, F]`` / ``[P, T', 2]``, and the
head is trained on them with Adam (a cosine schedule) for ``set_cfg.epochs`` epochs. After
each epoch the validation best-of-K ADE (the first K samples, as evaluation uses them) is
measured; the epoch with the lowest is kept. Never a test split.

Saved with ``save_sample_set(folder, ...)``: ``sample_set.npz`` (the head's parameters and
the feature standardisation) and ``sample_set.json`` (its config, the validation curve, the
chosen epoch, the commit), beside the run's ``best.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from kagt_jax.config import run_data_config
from kagt_jax.data import load_split
from kagt_jax.model.rng import stream
from kagt_jax.model.sample_set import (
    BEFORE_BASIS,
    BEFORE_SPEED,
    FIRST_SETTINGS,
    SetConfig,
    cv_plus,
    head_net,
    set_loss,
)
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.set_arrays import best_of_k, extracted_batches, feature_norm
from kagt_jax.training.social_fit import extract_windows, fit_windows

SET_NPZ, SET_JSON = "sample_set.npz", "sample_set.json"
BASIS_KEYS = ("basis", "basis_mean")  # a set's fixed arrays beside mean and std, if any


def extract(model_cfg, variables, split, data_cfg, copies: int = 1, seed: int = 0,
            speed_norm: bool = False, copy_speed: float = 1.0):
    """Flat per-pedestrian arrays of one split: ``feats [P, F]``, ``gt [P, T', 2]`` (the
    future relative to the last observed position, in the pedestrian's frame), ``v [P, 2]``
    (its last observed step, same frame) and ``s [P]`` (what its offsets are multiplied by:
    ``offset_scale``). ``copies > 1`` adds transformed versions (``copy_speed``: sped up
    too); ``speed_norm``: ``SetConfig.speed_norm``'s features."""
    acc: dict = {"feats": [], "gt": [], "v": [], "s": []}
    for _, got in extracted_batches(model_cfg, variables, split, data_cfg, copies, seed,
                                    speed_norm, copy_speed):
        real = got["mask"] > 0
        for k, x in acc.items():
            x.append(got[k][real])
    return {k: np.concatenate(v).astype(np.float32) for k, v in acc.items()}


def _tracks(net, params, mean, std, feats, v, s, basis=None):
    off = net.apply({"params": params}, feats, mean, std, basis) * s[:, None, None, None]
    return cv_plus(off, v)  # [P, K, T', 2]


# How many training pedestrians the basis and the anchors are computed from (a random
# subset when there are more; the fit's own seed).
SHAPE_SAMPLE = 20000


def target_offsets(data: dict) -> np.ndarray:
    """What the head's offsets should be for each pedestrian of ``extract``'s arrays:
    ``[P, 2 T']``, the future less constant velocity, in units of ``offset_scale``."""
    gt, v, s = data["gt"], data["v"], _scale(data)
    t = np.arange(1, gt.shape[1] + 1, dtype=np.float32)[:, None]
    return ((gt - v[:, None, :] * t) / s[:, None, None]).reshape(len(gt), -1)


def kmeans(x: np.ndarray, k: int, rng, iters: int = 25) -> np.ndarray:
    """Lloyd's k-means of ``x [P, D]`` from a k-means++ start: ``[k, D]`` centres, sorted
    by their norm (the first the nearest to no offset: sample 0 starts nearest constant
    velocity)."""
    c = [x[rng.integers(len(x))]]
    d2 = np.sum((x - c[0]) ** 2, -1)
    for _ in range(1, k):
        c.append(x[rng.choice(len(x), p=d2 / d2.sum())])
        d2 = np.minimum(d2, np.sum((x - c[-1]) ** 2, -1))
    c = np.stack(c)
    for _ in range(iters):
        a = np.argmin(((x[:, None] - c[None]) ** 2).sum(-1), -1)
        c = np.stack([x[a == j].mean(0) if np.any(a == j) else c[j] for j in range(k)])
    return c[np.argsort(np.sum(c * c, -1), kind="stable")].astype(np.float32)


def head_shape(train_data: dict, set_cfg: SetConfig) -> dict:
    """The fixed parts of a head that ``set_cfg`` asks for, from the training arrays:
    ``{"basis" [r, 2 T'], "basis_mean" [2 T']}`` (the first r principal directions of
    ``target_offsets`` and their mean) when ``set_cfg.basis``, and ``{"anchors" [K, W]}``
    (k-means centres of the offsets, or of their coefficients on the basis) when
    ``set_cfg.anchors``; ``{}`` for neither."""
    if not (set_cfg.basis or set_cfg.anchors):
        return {}
    rng = np.random.default_rng(set_cfg.seed)
    x = target_offsets(train_data)
    if len(x) > SHAPE_SAMPLE:
        x = x[rng.choice(len(x), SHAPE_SAMPLE, replace=False)]
    got = {}
    if set_cfg.basis:
        m = x.mean(0)
        _, _, vt = np.linalg.svd(x - m, full_matrices=False)
        got = {"basis": vt[:set_cfg.basis].astype(np.float32), "basis_mean": m}
        x = (x - m) @ got["basis"].T
    if set_cfg.anchors:
        got["anchors"] = kmeans(x, set_cfg.k, rng)
    return got


def _scale(data: dict) -> np.ndarray:
    """``data["s"]``, or ones for arrays extracted before it existed (the search's cache)."""
    return data["s"] if "s" in data else np.ones(len(data["gt"]), np.float32)


def fit_sample_set(run_folder, set_cfg: SetConfig | None = None, data_root=None,
                   log=print, run=None) -> tuple[dict, dict]:
    """Fit the head on the run's frozen model; returns ``(set_vars, report)``, ``set_vars =
    {"params", "mean", "std"}`` of the best validation epoch (module docstring). ``run``:
    the folder's ``(config, variables)`` when the caller has loaded them already."""
    set_cfg = set_cfg or SetConfig()
    cfg, variables = run or load_run_variables(run_folder)
    data_cfg = run_data_config(cfg)
    t0 = time.time()
    tr = load_split(cfg.scene, "train", data_cfg, data_root)
    va = load_split(cfg.scene, "val", data_cfg, data_root)
    if set_cfg.social:  # the social decoder: fitted on whole windows
        args = (set_cfg.speed_norm, set_cfg.copy_speed)
        tw = extract_windows(cfg.model, variables, tr, data_cfg, set_cfg.copies, set_cfg.seed,
                             *args)
        vw = extract_windows(cfg.model, variables, va, data_cfg, 1, set_cfg.seed, *args)
        if log:
            log(f"sample set {Path(run_folder).name} (social): {len(tr.n)} training and "
                f"{len(va.n)} validation windows ({time.time() - t0:.1f} s)")
        return fit_windows(tw, vw, set_cfg, log)
    train_data = extract(cfg.model, variables, tr, data_cfg, set_cfg.copies, set_cfg.seed,
                         set_cfg.speed_norm, set_cfg.copy_speed)
    val_data = extract(cfg.model, variables, va, data_cfg, 1, set_cfg.seed, set_cfg.speed_norm)
    if log:
        log(f"sample set {Path(run_folder).name}: {len(train_data['gt'])} training and "
            f"{len(val_data['gt'])} validation pedestrians ({time.time() - t0:.1f} s)")
    return fit_arrays(train_data, val_data, set_cfg, log)


def fit_epochs(train_data: dict, val_data: dict, set_cfg: SetConfig):
    """The fit of ``fit_arrays``, one epoch at a time: yields ``(row, params)`` after each
    epoch, ``row = {"epoch", "train_loss", "val_ade", "val_fde", "val_ade_k1"}`` (per-agent
    best of ``set_cfg.k`` on the val arrays). A search stops it early by not asking on."""
    feats = train_data["feats"]
    mean, std = feature_norm(feats)
    T = train_data["gt"].shape[1]
    net = head_net(set_cfg, T)
    shape = head_shape(train_data, set_cfg)
    basis = (shape["basis"], shape["basis_mean"]) if "basis" in shape else None
    key = stream(set_cfg.seed, "set_fit")
    params = net.init(key, feats[:1], mean, std, basis)["params"]
    if "anchors" in shape:  # each sample starts at its own centre
        params = {**params, "out": {**params["out"],
                                    "bias": jnp.asarray(shape["anchors"].reshape(-1))}}
    P = len(feats)
    steps_per_epoch = max(P // set_cfg.batch, 1)
    sched = optax.cosine_decay_schedule(set_cfg.lr, steps_per_epoch * set_cfg.epochs)
    tx = optax.adam(sched)
    opt = tx.init(params)

    @jax.jit
    def update(params, opt, f, g, v, s):
        def loss(p):
            return jnp.mean(set_loss(_tracks(net, p, mean, std, f, v, s, basis), g, set_cfg))

        val, grad = jax.value_and_grad(loss)(params)
        upd, opt = tx.update(grad, opt, params)
        return optax.apply_updates(params, upd), opt, val

    @jax.jit
    def score(params, f, g, v, s, w):
        tr = _tracks(net, params, mean, std, f, v, s, basis)
        a, fd = best_of_k(tr, g, set_cfg.k)
        a0 = jnp.mean(jnp.sqrt(jnp.sum(jnp.square(tr[:, 0] - g), -1)), -1)
        return jnp.stack([jnp.sum(a * w), jnp.sum(fd * w), jnp.sum(a0 * w)])

    def val_scores(params, chunk=4096):
        n = len(val_data["gt"])
        tot = np.zeros(3)
        cols = [val_data["feats"], val_data["gt"], val_data["v"], _scale(val_data)]
        for i in range(0, n, chunk):  # fixed chunks, the last one padded: one compilation
            part = [c[i:i + chunk] for c in cols]
            pad = chunk - len(part[1])
            w = np.r_[np.ones(len(part[1])), np.zeros(pad)].astype(np.float32)
            part = [np.concatenate([x, np.zeros((pad,) + x.shape[1:], x.dtype)]) for x in part]
            tot += np.asarray(jax.device_get(score(params, *part, w)))
        return tot / n

    rng = np.random.default_rng(set_cfg.seed)
    train_s = _scale(train_data)
    for epoch in range(set_cfg.epochs):
        perm = rng.permutation(P)
        losses = []
        for s in range(steps_per_epoch):
            i = perm[s * set_cfg.batch:(s + 1) * set_cfg.batch]
            params, opt, lv = update(params, opt, feats[i], train_data["gt"][i],
                                     train_data["v"][i], train_s[i])
            losses.append(lv)
        ade, fde, ade0 = val_scores(params)
        yield ({"epoch": epoch, "train_loss": float(np.mean(jax.device_get(losses))),
                "val_ade": float(ade), "val_fde": float(fde), "val_ade_k1": float(ade0)},
               params)


def fit_arrays(train_data: dict, val_data: dict, set_cfg: SetConfig, log=print):
    """The fit itself on ``extract``'s arrays (see ``fit_sample_set``): ``fit_epochs`` to the
    end, keeping the epoch of the lowest val best-of-K ADE."""
    mean, std = feature_norm(train_data["feats"])
    history, best = [], (np.inf, 0, None)
    for row, params in fit_epochs(train_data, val_data, set_cfg):
        history.append(row)
        epoch, ade, fde = row["epoch"], row["val_ade"], row["val_fde"]
        if ade < best[0]:
            best = (float(ade), epoch, params)
        if log and (epoch % 10 == 9 or epoch == set_cfg.epochs - 1):
            log(f"  epoch {epoch + 1}: train {row['train_loss']:.4f}, val best-of-"
                f"{set_cfg.k} ADE {ade:.4f} FDE {fde:.4f}, sample-0 ADE {row['val_ade_k1']:.4f}")
    set_vars = {"params": jax.device_get(best[2]), "mean": mean, "std": std,
                **{k: v for k, v in head_shape(train_data, set_cfg).items() if k != "anchors"}}
    report = {"config": dataclasses.asdict(set_cfg), "best_epoch": best[1],
              "val_ade": best[0], "val_fde": history[best[1]]["val_fde"],
              "val_ade_k1": history[best[1]]["val_ade_k1"], "history": history,
              "n_train": int(len(train_data["feats"])), "n_val": int(len(val_data["gt"]))}
    return set_vars, report


def save_sample_set(folder, set_vars: dict, report: dict, extra: dict | None = None) -> None:
    """Write ``sample_set.npz`` and ``sample_set.json`` into ``folder``."""
    folder = Path(folder)
    flat = {k: np.asarray(set_vars[k]) for k in ("mean", "std", *BASIS_KEYS) if k in set_vars}
    for path, x in jax.tree_util.tree_leaves_with_path(set_vars["params"]):
        flat["params/" + "/".join(p.key for p in path)] = np.asarray(x)
    with open(folder / SET_NPZ, "wb") as f:
        np.savez_compressed(f, **flat)
    (folder / SET_JSON).write_text(json.dumps({**report, **(extra or {})}, indent=1) + "\n")


def load_sample_set(folder) -> tuple[dict, SetConfig] | None:
    """``(set_vars, SetConfig)`` of a folder's fitted sample set, or None when it has none."""
    folder = Path(folder)
    if not (folder / SET_NPZ).is_file():
        return None
    saved = json.loads((folder / SET_JSON).read_text())["config"]
    # a field the record lacks did not exist when it was fitted (``depth``, added by the
    # search; the speed options): it had the first settings' value
    cfg = SetConfig(**{**FIRST_SETTINGS, **BEFORE_SPEED, **BEFORE_BASIS, **saved})
    params: dict = {}
    with np.load(folder / SET_NPZ) as z:
        for k in z.files:
            if k.startswith("params/"):
                d = params
                *path, leaf = k[len("params/"):].split("/")
                for p in path:
                    d = d.setdefault(p, {})
                d[leaf] = jnp.asarray(z[k])
        fixed = {k: jnp.asarray(z[k]) for k in ("mean", "std", *BASIS_KEYS) if k in z.files}
    return {"params": params, **fixed}, cfg


__all__ = ["BASIS_KEYS", "SET_JSON", "SET_NPZ", "best_of_k", "extract", "feature_norm",
           "fit_arrays", "fit_epochs", "fit_sample_set", "head_shape", "kmeans",
           "load_sample_set", "save_sample_set", "target_offsets"]
