"""Training: the train state, a jitted step over device-resident data, the epoch loop.

The state is a pytree ``{"params", "batch_stats", "opt_state", "step"}``. Batches are drawn
from the split held on the device (``DeviceSplit``: ``pos, rel [W, 20, N_max, 2]``,
``mask [W, N_max]``) by index (``idx [B]``, ``-1`` = filler), so a step moves only ``B``
integers to the device. Everything random derives from ``(seed, step)`` and the shuffle from
``(data_seed, epoch)``, so a resumed run continues exactly as if it had never stopped.
"""

from __future__ import annotations

import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .checkpoint import RunDir
from .config import Config
from .data import Split, bucket_size, eval_plan, load_split, train_plan
from .losses import nll_per_window, total_loss
from .model import TrajectoryModel, init_variables


class TrainingDiverged(RuntimeError):
    """A non-finite loss; the message names the epoch and step."""


class DeviceSplit(NamedTuple):
    pos: jax.Array
    rel: jax.Array
    mask: jax.Array


def to_device(split: Split, buckets) -> DeviceSplit:
    """Upload a split padded to the bucket of its largest window."""
    n = bucket_size(split.max_n, buckets)
    pad = n - split.max_n
    p4 = ((0, 0), (0, 0), (0, pad), (0, 0))
    return DeviceSplit(jnp.asarray(np.pad(split.pos, p4)), jnp.asarray(np.pad(split.rel, p4)),
                       jnp.asarray(np.pad(split.mask, ((0, 0), (0, pad)))))


def gather(data: DeviceSplit, idx, n_pad: int):
    """``(pos, rel [B, 20, n_pad, 2], mask [B, n_pad])`` for windows ``idx`` (``-1``: empty)."""
    valid = idx >= 0
    safe = jnp.where(valid, idx, 0)
    pos = data.pos[safe, :, :n_pad]
    rel = data.rel[safe, :, :n_pad]
    mask = data.mask[safe, :n_pad] * valid[:, None].astype(data.mask.dtype)
    return pos, rel, mask


def steps_per_epoch(split: Split, cfg: Config) -> int:
    return len(train_plan(split, cfg.train.batch_size, cfg.data.buckets, cfg.train.data_seed, 0,
                          cfg.train.batching))


def make_optimizer(cfg: Config, steps: int) -> optax.GradientTransformation:
    """Plain SGD (no momentum), ``lr`` then ``lr * lr_decay`` from epoch ``lr_decay_epoch``."""
    t = cfg.train
    sched = optax.piecewise_constant_schedule(t.lr, {t.lr_decay_epoch * steps: t.lr_decay})
    return optax.sgd(sched)


def lr_at_epoch(cfg: Config, epoch: int) -> float:
    t = cfg.train
    return t.lr * (t.lr_decay if epoch >= t.lr_decay_epoch else 1.0)


def seed_keys(seed: int):
    """``(init_key, loss_root)`` for a seed."""
    k = jax.random.split(jax.random.PRNGKey(seed))
    return k[0], k[1]


def init_state(cfg: Config, steps_per_epoch: int, seed: int | None = None) -> dict:
    seed = cfg.train.seed if seed is None else seed
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    v = init_variables(model, seed_keys(seed)[0], obs_len=cfg.data.obs_len)
    tx = make_optimizer(cfg, steps_per_epoch)
    return {"params": v["params"], "batch_stats": v["batch_stats"],
            "opt_state": tx.init(v["params"]), "step": jnp.zeros((), jnp.int32)}


def make_step(cfg: Config, tx: optax.GradientTransformation):
    """Pure ``step(state, data, idx, alpha, loss_root, n_pad) -> (state, (loss, nll, mmd))``."""
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def step(state, data, idx, alpha, loss_root, n_pad):
        _, rel, mask = gather(data, idx, n_pad)
        key = jax.random.fold_in(loss_root, state["step"])

        def loss_fn(params):
            out, upd = model.apply({"params": params, "batch_stats": state["batch_stats"]},
                                   rel[:, :obs_len], mask, train=True, mutable=["batch_stats"])
            loss, (nll, mmd) = total_loss(key, out, rel[:, obs_len:], mask, alpha,
                                          cfg.train.mmd_max)
            return loss, (upd["batch_stats"], nll, mmd)

        (loss, (bs, nll, mmd)), g = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        updates, opt = tx.update(g, state["opt_state"], state["params"])
        new = {"params": optax.apply_updates(state["params"], updates), "batch_stats": bs,
               "opt_state": opt, "step": state["step"] + 1}
        return new, jnp.stack([loss, nll, mmd])

    return step


def make_val(cfg: Config):
    """Pure ``val(variables, data, idx, n_pad) -> sum over real windows of the window NLL``."""
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def val(variables, data, idx, n_pad):
        _, rel, mask = gather(data, idx, n_pad)
        out = model.apply(variables, rel[:, :obs_len], mask, train=False)
        return jnp.sum(nll_per_window(out, rel[:, obs_len:], mask))

    return val


class Compiled:
    """jit (optionally vmapped over members) versions of step and val, one per ``n_pad``."""

    def __init__(self, cfg: Config, tx, members: bool = False):
        step, val = make_step(cfg, tx), make_val(cfg)
        if members:
            step = jax.vmap(step, in_axes=(0, None, None, 0, 0, None))
            val = jax.vmap(val, in_axes=(0, None, None, None))
        self._step = jax.jit(step, static_argnums=5, donate_argnums=0)
        self._val = jax.jit(val, static_argnums=3)

    def step(self, state, data, idx, alpha, loss_root, n_pad):
        return self._step(state, data, idx, alpha, loss_root, n_pad)

    def val(self, variables, data, idx, n_pad):
        return self._val(variables, data, idx, n_pad)


def load_data(cfg: Config, data_root=None):
    train = load_split(cfg.scene, "train", cfg.data, data_root)
    if cfg.train.max_train_windows and cfg.train.max_train_windows < train.num_windows:
        rng = np.random.default_rng(cfg.train.data_seed)
        keep = np.sort(rng.choice(train.num_windows, cfg.train.max_train_windows, replace=False))
        train = train.subset(keep)
    val = load_split(cfg.scene, "val", cfg.data, data_root)
    if cfg.train.max_train_windows:  # smoke runs: a matching slice of validation
        k = max(1, min(val.num_windows, cfg.train.max_train_windows // 4))
        val = val.subset(np.arange(k))
    return train, val


def run_epoch(comp: Compiled, state, train: Split, dtrain: DeviceSplit, cfg: Config, epoch,
              alpha, loss_root):
    """One epoch of updates; returns ``(state, losses [steps, (members,) 3])`` (on device)."""
    plan = train_plan(train, cfg.train.batch_size, cfg.data.buckets, cfg.train.data_seed,
                      epoch, cfg.train.batching)
    losses = []
    for idx, n_pad in plan:
        state, m = comp.step(state, dtrain, jnp.asarray(idx, jnp.int32), alpha, loss_root, n_pad)
        losses.append(m)
    return state, jnp.stack(losses)


def validate(comp: Compiled, variables, val: Split, dval: DeviceSplit, cfg: Config):
    tot = 0.0
    for idx, n_pad in eval_plan(val, cfg.data.buckets, nodes_per_batch=4096):
        tot = tot + comp.val(variables, dval, jnp.asarray(idx, jnp.int32), n_pad)
    return tot / val.num_windows


def check_finite(losses: np.ndarray, epoch: int, steps: int, what: str = "") -> None:
    bad = ~np.isfinite(losses)
    if bad.any():
        j = int(np.argwhere(bad)[0][0])
        raise TrainingDiverged(
            f"{what}non-finite loss ({losses[j].ravel()[0]}) at epoch {epoch}, step {j} "
            f"(global step {epoch * steps + j}); training stopped, the checkpoints of the "
            "last good epoch are kept"
        )


def history_row(cfg: Config, epoch: int, losses: np.ndarray, val_loss: float, windows: int,
                train_s: float, epoch_s: float, best: bool) -> dict:
    """One ``metrics.jsonl`` line; ``losses [steps, 3]`` holds (loss, nll, mmd) per step."""
    return {"epoch": epoch, "train_loss": float(losses[:, 0].mean()),
            "train_nll": float(losses[:, 1].mean()), "train_mmd": float(losses[:, 2].mean()),
            "val_loss": val_loss, "lr": lr_at_epoch(cfg, epoch),
            "windows_per_s": windows / train_s, "epoch_s": epoch_s, "best": best}


class Progress:
    """A one-line progress bar on a terminal, one line per ``every`` epochs otherwise."""

    def __init__(self, total: int, enabled: bool = True, every: int = 10):
        self.total, self.enabled, self.every = total, enabled, every
        self.tty = sys.stderr.isatty()

    def update(self, row: dict) -> None:
        if not self.enabled:
            return
        e = row["epoch"] + 1
        done = int(30 * e / self.total)
        msg = (f"[{'#' * done}{'.' * (30 - done)}] epoch {e}/{self.total} "
               f"loss {row['train_loss']:.4f} val {row['val_loss']:.4f} lr {row['lr']:g} "
               f"{row['windows_per_s']:.0f} win/s")
        if self.tty:
            print("\r" + msg, end="\n" if e == self.total else "", file=sys.stderr, flush=True)
        elif e % self.every == 0 or e == self.total or e == 1:
            print(msg, file=sys.stderr, flush=True)


def train(cfg: Config, workdir, resume: bool = False, data_root=None, progress: bool = True,
          stop_after: int | None = None) -> dict:
    """Train ``cfg`` into ``workdir``; returns ``{"history", "best_epoch", "best_val", ...}``.

    ``resume``: continue from the latest checkpoint. Without it, a folder that already holds
    checkpoints is refused. ``stop_after``: stop (as if interrupted) after that many epochs
    of this call.
    """
    run = RunDir(workdir)
    train_s, val_s = load_data(cfg, data_root)
    spe = steps_per_epoch(train_s, cfg)
    tx = make_optimizer(cfg, spe)
    state = init_state(cfg, spe)
    start, history, best = 0, [], {"epoch": -1, "val_loss": math.inf}
    if run.latest_epoch("latest") is not None:
        if not resume:
            raise FileExistsError(f"{run.path} already holds a run; pass --resume to continue "
                                  "it or choose another --workdir")
        saved = run.read_config()
        if saved.to_dict() != cfg.to_dict():
            raise ValueError(f"{run.path}: --resume with a config that differs from the run's "
                             "config.json")
        last, state = run.restore("latest", state)
        start = last + 1
        history = [h for h in run.read_history() if h["epoch"] <= last]
        run.write_history(history)
        best = run.read_best() or best
    else:
        run.write_config(cfg)
        run.write_history([])
    comp = Compiled(cfg, tx)
    dtrain, dval = to_device(train_s, cfg.data.buckets), to_device(val_s, cfg.data.buckets)
    loss_root = seed_keys(cfg.train.seed)[1]
    alpha = jnp.asarray(cfg.train.alpha, jnp.float32)
    bar = Progress(cfg.train.epochs, progress)
    t_run = time.perf_counter()
    end = cfg.train.epochs if stop_after is None else min(cfg.train.epochs, start + stop_after)
    try:
        for epoch in range(start, end):
            t0 = time.perf_counter()
            state, losses = run_epoch(comp, state, train_s, dtrain, cfg, epoch, alpha, loss_root)
            losses = np.asarray(losses)
            t1 = time.perf_counter()
            check_finite(losses[:, 0], epoch, spe)
            variables = {"params": state["params"], "batch_stats": state["batch_stats"]}
            val_loss = float(validate(comp, variables, val_s, dval, cfg))
            if not math.isfinite(val_loss):
                raise TrainingDiverged(f"non-finite validation loss at epoch {epoch}; "
                                       "the checkpoints of the last good epoch are kept")
            improved = val_loss < best["val_loss"]
            row = history_row(cfg, epoch, losses, val_loss, train_s.num_windows, t1 - t0,
                              time.perf_counter() - t0, improved)
            if improved:
                best = {"epoch": epoch, "val_loss": val_loss}
                run.save("best", epoch, state)
            if (epoch + 1) % cfg.train.checkpoint_every == 0 or epoch + 1 == end:
                run.save("latest", epoch, state)
            run.wait()  # best.json must never point at an unfinished checkpoint
            if improved:
                run.write_best(best)
            run.append_history(row)
            history.append(row)
            bar.update(row)
    finally:
        run.close()
    return {"history": history, "best_epoch": best["epoch"], "best_val": best["val_loss"],
            "workdir": str(run.path), "wall_s": time.perf_counter() - t_run,
            "state": state}


def default_workdir(cfg: Config) -> str:
    return f"runs/{cfg.scene}-{cfg.model.variant}-a{cfg.train.alpha:g}-s{cfg.train.seed}"
