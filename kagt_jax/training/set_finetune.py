"""Fine-tuning a run's KAGT encoder end to end with its learned sample set
(docs/decisions.md, "The encoder fine-tuned with the set").

``kagt_jax.training.sample_set`` fits the set head on the frozen model's features. Here both
are trained together on the set objective (``set_loss``: relaxed winner-takes-all over the K
tracks plus sample 0's own error): the backbone's parameters (its BatchNorm layers in eval
mode: the running statistics stay, their scale and bias learn) and the head's, each with its
own Adam learning rate on a cosine schedule, the feature standardisation of the head's fit
kept. Batches are windows padded to the eval buckets (``eval_plan``, ``cap=False``: one
program per bucket), each window of a step rotated by a uniform angle and mirrored with
probability 1/2 with probability ``transform`` (the head's fit saw half its copies so), its
pedestrians and steps alike. After each epoch the validation best-of-K ADE and FDE (per
agent, the first K tracks, as evaluation uses them) are measured, and before the first
(epoch 0: the head and backbone as fitted); the epoch of the lowest val ADE + FDE is kept,
so a fine-tune is never worse on validation than its start. Never a test split.

``finetune_set(cfg, variables, set_vars, set_cfg, ft_cfg, train, val)`` -> ``(variables,
set_vars, report)``; ``save_finetuned(folder, ...)`` writes a folder that loads like a
committed run with its sample set (``config.json``, ``best.npz``, ``sample_set.*``), so the
evaluation and ``Predictor`` serve it as they serve ``kagt_plus``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from kagt_jax.config import run_data_config
from kagt_jax.data import eval_plan, make_batch
from kagt_jax.model.network import init_variables, model_of
from kagt_jax.model.rng import stream
from kagt_jax.model.sample_set import (
    SetConfig,
    agent_frame,
    agent_tracks,
    basis_of,
    encoder_and_out,
    head_net,
    head_offsets,
    rotate,
    set_features,
    set_loss,
)
from kagt_jax.training.augment import augment
from kagt_jax.training.sample_set import save_sample_set
from kagt_jax.training.variables import save_variables_npz

FT_JSON = "finetune.json"


@dataclass(frozen=True)
class FinetuneConfig:
    """The end-to-end fine-tune of a run's backbone and set head."""

    epochs: int = 8
    lr_backbone: float = 1e-4  # Adam, cosine to 0 over the epochs; 0 keeps the backbone frozen
    lr_head: float = 3e-4
    nodes: int = 512  # padded pedestrian slots per update (windows of one bucket)
    transform: float = 0.5  # share of windows rotated (uniform angle) and mirrored (p 1/2)
    clip: float = 1.0  # global gradient norm
    seed: int = 0
    # "run": start from the run's backbone and its fitted head; "scratch": both re-initialised
    # (``scratch_start``), the run's config and the head's feature standardisation kept
    init: str = "run"


def scratch_start(model, variables: dict, set_vars: dict, set_cfg: SetConfig, pred_len: int,
                  seed: int) -> tuple[dict, dict]:
    """Fresh parameters for ``init = "scratch"``: the backbone's from its initialiser and its
    BatchNorm statistics 0 / 1 (in eval mode each BatchNorm is then a learnable affine map),
    the head's from its own; ``set_vars``' other arrays (the feature standardisation, a
    basis) kept. Returns ``(variables, set_vars)``."""
    root = stream(seed, "set_scratch")
    fresh = init_variables(model, jax.random.fold_in(root, 0))
    stats = jax.tree_util.tree_map_with_path(
        lambda path, x: (jnp.ones_like(x) if path[-1].key == "var" else jnp.zeros_like(x)),
        variables["batch_stats"])
    mean = jnp.asarray(set_vars["mean"])
    head = head_net(set_cfg, pred_len).init(jax.random.fold_in(root, 1), mean[None],
                                            mean, jnp.asarray(set_vars["std"]),
                                            basis_of(set_vars))["params"]
    return ({"params": fresh["params"], "batch_stats": stats}, {**set_vars, "params": head})


def window_batches(split, data_cfg, nodes: int) -> list:
    """``eval_plan``'s batches of ``split`` (every window once, one shape per bucket) as
    numpy ``Batch`` tuples."""
    return [make_batch(split, idx, n) for idx, n in eval_plan(split, data_cfg.eval_buckets,
                                                              nodes, cap=False)]


def _tracks_and_truth(model, set_cfg, obs_len, variables, head, fixed, pos, rel, mask):
    """Agent-frame tracks ``[B, N, K, T', 2]`` and truth ``[B, N, T', 2]`` of a batch
    (``fixed``: the set's arrays other than its parameters, ``mean``, ``std``, a basis)."""
    obs_rel, obs_pos = rel[:, :obs_len], pos[:, :obs_len]
    out, enc = encoder_and_out(model, variables, obs_rel, mask, obs_pos)
    feats = set_features(obs_rel, obs_pos, mask, out, enc, set_cfg.speed_norm)
    off = head_offsets(fixed, feats, set_cfg, out.shape[1], params=head)
    tracks = agent_tracks(off, obs_rel, set_cfg.speed_norm)
    fut = (pos[:, obs_len:] - pos[:, obs_len - 1:obs_len]).transpose(0, 2, 1, 3)
    return tracks, rotate(fut, agent_frame(obs_rel)[:, :, None])


def _programs(model, obs_len, set_cfg: SetConfig, ft: FinetuneConfig, fixed, batch_stats,
              steps: int):
    def adam(lr):
        if lr <= 0:
            return optax.set_to_zero()
        return optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1)))

    tx = optax.chain(optax.clip_by_global_norm(ft.clip), optax.multi_transform(
        {"backbone": adam(ft.lr_backbone), "head": adam(ft.lr_head)},
        lambda p: {k: jax.tree.map(lambda _, k=k: k, v) for k, v in p.items()}))

    def loss(p, pos, rel, mask):
        v = {"params": p["backbone"], "batch_stats": batch_stats}
        tr, gt = _tracks_and_truth(model, set_cfg, obs_len, v, p["head"], fixed, pos, rel,
                                   mask)
        per = set_loss(tr, gt, set_cfg)  # [B, N]
        return jnp.sum(per * mask) / jnp.maximum(jnp.sum(mask), 1.0)

    @jax.jit
    def update(p, opt, pos, rel, mask, key):
        ka, kw = jax.random.split(key)
        pa, ra = augment(ka, pos, rel, rotate=True, speed=1.0, flip=True)
        sel = jax.random.bernoulli(kw, ft.transform, (pos.shape[0],))[:, None, None, None]
        pos, rel = jnp.where(sel, pa, pos), jnp.where(sel, ra, rel)
        val, grad = jax.value_and_grad(loss)(p, pos, rel, mask)
        upd, opt = tx.update(grad, opt, p)
        return optax.apply_updates(p, upd), opt, val

    @jax.jit
    def score(p, pos, rel, mask):
        v = {"params": p["backbone"], "batch_stats": batch_stats}
        tr, gt = _tracks_and_truth(model, set_cfg, obs_len, v, p["head"], fixed, pos, rel,
                                   mask)
        d = jnp.sqrt(jnp.sum(jnp.square(tr[:, :, :set_cfg.k] - gt[:, :, None]), -1))
        ade, fde = jnp.min(jnp.mean(d, -1), -1), jnp.min(d[..., -1], -1)  # [B, N]
        return jnp.stack([jnp.sum(ade * mask), jnp.sum(fde * mask), jnp.sum(mask)])

    return tx, update, score


def finetune_set(cfg, variables: dict, set_vars: dict, set_cfg: SetConfig,
                 ft: FinetuneConfig, train, val, log=print):
    """Fine-tune ``variables`` (a run's ``{'params', 'batch_stats'}``) and its fitted
    ``set_vars`` on the ``train`` split, choosing the epoch on ``val`` (module docstring).
    Returns ``(variables, set_vars, report)``; ``report["history"]`` has one row per epoch
    (epoch 0: the start) with ``train_loss``, ``val_ade``, ``val_fde``."""
    data_cfg = run_data_config(cfg)
    obs_len = data_cfg.obs_len
    model = model_of(cfg.model, data_cfg.pred_len)
    if ft.init == "scratch":
        variables, set_vars = scratch_start(model, variables, set_vars, set_cfg,
                                            data_cfg.pred_len, ft.seed)
    elif ft.init != "run":
        raise ValueError(f"FinetuneConfig.init must be 'run' or 'scratch', not {ft.init!r}")
    fixed = {k: jnp.asarray(x) for k, x in set_vars.items() if k != "params"}
    tb = window_batches(train, data_cfg, ft.nodes)
    vb = window_batches(val, data_cfg, 2048)
    tx, update, score = _programs(model, obs_len, set_cfg, ft, fixed, variables["batch_stats"],
                                  len(tb) * ft.epochs)
    p = {"backbone": variables["params"], "head": set_vars["params"]}
    opt = tx.init(p)

    def val_scores(p):
        tot = np.zeros(3)
        for b in vb:
            tot += np.asarray(jax.device_get(score(p, b.pos, b.rel, b.mask)))
        return tot[0] / tot[2], tot[1] / tot[2]

    t0 = time.time()
    ade, fde = val_scores(p)
    history = [{"epoch": 0, "train_loss": None, "val_ade": float(ade), "val_fde": float(fde)}]
    best = (ade + fde, 0, jax.device_get(p))
    key = stream(ft.seed, "set_finetune")
    rng = np.random.default_rng(ft.seed)
    for epoch in range(1, ft.epochs + 1):
        losses = []
        for s, i in enumerate(rng.permutation(len(tb))):
            b = tb[i]
            k = jax.random.fold_in(jax.random.fold_in(key, epoch), s)
            p, opt, lv = update(p, opt, b.pos, b.rel, b.mask, k)
            losses.append(lv)
        loss = float(np.mean(jax.device_get(losses)))
        if not np.isfinite(loss):
            log(f"  epoch {epoch}: the training loss is {loss}; stopped, the best epoch kept")
            break
        ade, fde = val_scores(p)
        history.append({"epoch": epoch, "train_loss": loss, "val_ade": float(ade),
                        "val_fde": float(fde)})
        if ade + fde < best[0]:
            best = (ade + fde, epoch, jax.device_get(p))
        if log:
            log(f"  epoch {epoch}/{ft.epochs}: train {loss:.4f}, val best-of-{set_cfg.k} ADE "
                f"{ade:.4f} FDE {fde:.4f} ({time.time() - t0:.0f} s)")
    pb = best[2]
    out_vars = {"params": pb["backbone"], "batch_stats": jax.device_get(variables["batch_stats"])}
    out_set = {"params": pb["head"], **{k: np.asarray(x) for k, x in fixed.items()}}
    row = history[best[1]]
    report = {"finetune": dataclasses.asdict(ft), "config": dataclasses.asdict(set_cfg),
              "best_epoch": best[1], "val_ade": row["val_ade"], "val_fde": row["val_fde"],
              "start": history[0], "history": history, "seconds": time.time() - t0,
              "n_train_windows": int(train.num_windows), "n_val_windows": int(val.num_windows)}
    return out_vars, out_set, report


def save_finetuned(folder, run_folder, variables: dict, set_vars: dict, report: dict,
                   extra: dict | None = None) -> Path:
    """Write the fine-tuned pair as a run folder of its own: the source run's ``config.json``
    and ``format.json``, ``best.npz`` (the fine-tuned variables), ``sample_set.npz`` /
    ``.json`` and ``finetune.json`` (the report)."""
    folder, run_folder = Path(folder), Path(run_folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "format.json"):
        if (run_folder / name).is_file():
            shutil.copyfile(run_folder / name, folder / name)
    save_variables_npz(folder / "best.npz", variables)
    set_report = {k: report[k] for k in ("config", "best_epoch", "val_ade", "val_fde")}
    save_sample_set(folder, set_vars, {**set_report, "finetuned_from": run_folder.name,
                                       **(extra or {})})
    (folder / FT_JSON).write_text(json.dumps({**report, "run": run_folder.name,
                                              **(extra or {})}, indent=1) + "\n")
    return folder


__all__ = ["FT_JSON", "FinetuneConfig", "finetune_set", "save_finetuned", "scratch_start",
           "window_batches"]
