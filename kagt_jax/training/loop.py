"""The training loop: one epoch loop for solo runs, resume, validation, the run's history.

Opening a run folder (a fresh start, or a resume repaired to its last committed epoch) is
``kagt_jax.training.resume``. The state is a ``steps.TrainState`` (flax's ``TrainState``
with ``batch_stats``; ``steps.init_state``).
Batches are drawn from the split held on the device (``DeviceSplit``: ``pos, rel
[W, 20, N_max, 2]``, ``mask [W, N_max]``) by index (``idx [B]``, ``-1`` = filler), so a step
moves only ``B`` integers to the device. Everything random derives from ``(seed, step)`` and
the shuffle from ``(data_seed, epoch)``, so a resumed run continues exactly as if it had never
stopped.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from kagt_jax.config import Config
from kagt_jax.config import validate as validate_config
from kagt_jax.data import Split, eval_plan, load_split, summary_line
from kagt_jax.errors import TrainingDiverged
from kagt_jax.names import RunName
from kagt_jax.training.events import EventLog
from kagt_jax.training.progress import Progress
from kagt_jax.training.resume import kept_message, open_run
from kagt_jax.training.rundir import CheckpointError, RunDir
from kagt_jax.training.steps import (  # noqa: F401  (re-exported: the trainer's API)
    DeviceSplit,
    StepMetrics,
    StepPrograms,
    TrainState,
    epoch_plan,
    init_state,
    lr_at_epoch,
    make_micro,
    make_optimizer,
    make_population_stats,
    make_step,
    make_val,
    replicate,
    seed_keys,
    stack_metrics,
    steps_per_epoch,
    to_device,
    train_devices,
)
from kagt_jax.training.variables import save_variables_npz


class Setup(NamedTuple):
    """What a training run (or a vmapped sweep) needs besides its state: the splits, the
    optimizer, the compiled steps, the splits on the device(s), the statistics plan."""

    cfg: Config
    train: Split
    val: Split
    steps: int  # updates per epoch
    tx: optax.GradientTransformation
    programs: StepPrograms
    dtrain: DeviceSplit  # on the first device
    dtrain_all: object  # DeviceSplit, or a tuple of them (data parallel)
    dval: DeviceSplit
    stats_plan: list | None  # bn_eval_plan, when recomputed statistics are needed
    devices: list


def setup(cfg: Config, data_root=None, devices=None, members: bool = False,
          conv: str = "conv") -> Setup:
    """Load and upload the data and compile the steps of ``cfg`` (``members``: vmapped over
    sweep members; ``conv``: the TXP-CNN's form, ``StepPrograms``): the one set-up the
    trainer, the sweep and the benchmarks share."""
    train_s, val_s = load_data(cfg, data_root)
    n_steps = steps_per_epoch(train_s, cfg)
    tx = make_optimizer(cfg, n_steps)
    programs = StepPrograms(cfg, members=members, conv=conv)
    devs = train_devices(cfg, devices)
    if len(devs) > 1:
        dtrain_all = replicate(train_s, cfg.data.buckets, devs)
        dtrain = dtrain_all[0]
    else:
        dtrain = dtrain_all = to_device(train_s, cfg.data.buckets)
    dval = to_device(val_s, cfg.data.buckets)
    recompute = cfg.train.bn_eval == "recompute" or (cfg.train.also_recompute and not members)
    stats_plan = bn_eval_plan(train_s, cfg) if recompute else None
    return Setup(cfg, train_s, val_s, n_steps, tx, programs, dtrain, dtrain_all, dval,
                 stats_plan, devs)


def train_epoch(s: Setup, state, epoch: int, alpha, loss_root, check):
    """One epoch of the one loop: the updates, ``check(losses)`` (raises on a non-finite
    loss), the evaluation statistics (``train.bn_eval``) and the validation NLL.

    Returns ``(state, losses, val ((members,)), took)``: ``losses`` the ``StepMetrics`` of
    ``[steps, (members)]`` numpy arrays, ``took`` the seconds the updates took."""
    t0 = time.perf_counter()
    state, losses = run_epoch(s.programs, state, s.train, s.dtrain_all, s.cfg, epoch, alpha,
                              loss_root)
    losses = jax.tree_util.tree_map(np.asarray, losses)
    took = time.perf_counter() - t0
    check(losses)
    # "recompute": the running averages are replaced by the average statistics of a
    # fixed set of training windows (training itself never reads them).
    state = state.replace(batch_stats=eval_batch_stats(s.programs, state, s.dtrain, s.stats_plan,
                                                       s.cfg))
    val = validate(s.programs, state.variables, s.val, s.dval, s.cfg)
    return state, losses, val, took


def load_data(cfg: Config, data_root=None):
    train = load_split(cfg.scene, "train", cfg.data, data_root)
    if cfg.train.max_train_windows and cfg.train.max_train_windows < train.num_windows:
        rng = np.random.default_rng(cfg.train.data_seed)
        keep = np.sort(rng.choice(train.num_windows, cfg.train.max_train_windows, replace=False))
        train = train.subset(keep)
    return train, run_val_split(cfg, load_split(cfg.scene, "val", cfg.data, data_root))


def run_val_split(cfg: Config, val: Split) -> Split:
    """The validation windows a run uses: all, or for a smoke run (``max_train_windows``)
    a matching slice of them."""
    if not cfg.train.max_train_windows:
        return val
    k = max(1, min(val.num_windows, cfg.train.max_train_windows // 4))
    return val.subset(np.arange(k))


def run_epoch(programs: StepPrograms, state, train: Split, dtrain: DeviceSplit, cfg: Config, epoch,
              alpha, loss_root):
    """One epoch of updates; returns ``(state, StepMetrics)`` of ``[steps, (members)]``
    arrays (on device)."""
    losses = []
    for item in epoch_plan(train, cfg, epoch):
        if cfg.train.batching == "iid":
            state, m = programs.iid_step(state, dtrain, item, alpha, loss_root)
        else:
            idx, n_pad = item
            state, m = programs.step(state, dtrain, jnp.asarray(idx, jnp.int32), alpha, loss_root,
                                 n_pad)
        losses.append(m)
    return state, stack_metrics(losses)


def bn_eval_plan(train: Split, cfg: Config):
    """The fixed training windows whose average statistics ``train.bn_eval = "recompute"``
    uses: ``train.bn_eval_windows`` of them, drawn once from ``train.data_seed``."""
    k = min(cfg.train.bn_eval_windows, train.num_windows)
    rng = np.random.default_rng([cfg.train.data_seed, 7919])
    idx = np.sort(rng.choice(train.num_windows, k, replace=False))
    sub = train.subset(idx)
    return [(np.where(i >= 0, idx[np.maximum(i, 0)], -1), n)
            for i, n in eval_plan(sub, cfg.data.buckets, nodes_per_batch=4096)]


def eval_batch_stats(programs: StepPrograms, state, dtrain: DeviceSplit, plan, cfg: Config):
    """The statistics validation and the saved checkpoints use (``train.bn_eval``)."""
    if cfg.train.bn_eval == "running":
        return state.batch_stats
    return programs.population_stats(state.variables, dtrain, plan)


def validate(programs: StepPrograms, variables, val: Split, dval: DeviceSplit, cfg: Config):
    tot = 0.0
    for idx, n_pad in eval_plan(val, cfg.data.buckets, nodes_per_batch=4096):
        tot = tot + programs.val(variables, dval, jnp.asarray(idx, jnp.int32), n_pad)
    return tot / val.num_windows


def check_finite(losses: np.ndarray, epoch: int, steps: int, what: str = "",
                 kept: str | Callable[[], str] = "the checkpoints of the last good epoch are "
                                                 "kept") -> None:
    """Raise ``TrainingDiverged`` at the first non-finite loss; ``kept`` (or what it returns)
    says what the stopped run keeps."""
    bad = ~np.isfinite(losses)
    if bad.any():
        kept = kept() if callable(kept) else kept
        j = int(np.argwhere(bad)[0][0])
        raise TrainingDiverged(
            f"{what}non-finite loss ({losses[j].ravel()[0]}) at epoch {epoch}, step {j} "
            f"(global step {epoch * steps + j}); training stopped, {kept}"
        )


def _finite_or_none(x: np.ndarray):
    m = float(np.mean(x))
    return m if math.isfinite(m) else None  # null: not computed (alpha = 0)


def history_row(cfg: Config, epoch: int, losses: np.ndarray, val_loss: float, windows: int,
                train_s: float, epoch_s: float, best: bool, devices: int = 1) -> dict:
    """One ``metrics.jsonl`` line from the epoch's ``StepMetrics`` (``[steps]`` arrays);
    ``devices``: how many the epoch was trained on (its float32 rounding follows it)."""
    return {"epoch": epoch, "train_loss": float(losses.loss.mean()),
            "train_nll": float(losses.nll.mean()), "train_mmd": _finite_or_none(losses.mmd),
            "val_loss": val_loss, "lr": lr_at_epoch(cfg, epoch),
            "windows_per_s": windows / train_s, "epoch_s": epoch_s, "best": best,
            "devices": devices}


# The writes of an epoch, in order (``TrainHooks.after_write`` is called after each):
# committing the previous epoch's checkpoint (its checksum), best.json when that checkpoint is
# the best, this epoch's metrics row, and the start of this epoch's save.
WRITE_POINTS = ("checksums", "best_json", "metrics_row", "saved")


@dataclass(frozen=True)
class TrainHooks:
    """Callbacks of ``train``. ``after_write(point, epoch)``: after each write of an epoch
    (``WRITE_POINTS``; the crash-safety tests end the process there to simulate a kill at
    each point); ``on_epoch(row)``: after an epoch's ``metrics.jsonl`` row is written."""

    after_write: Callable[[str, int], None] | None = None
    on_epoch: Callable[[dict], None] | None = None


@dataclass(frozen=True)
class TrainOptions:
    """How ``train`` runs (its keyword arguments, see there)."""

    resume: bool = False
    data_root: object = None
    progress: bool = True
    stop_after: int | None = None
    devices: object = None
    resume_from: str = "latest"
    report: Callable[[str], None] | None = None
    hooks: TrainHooks = TrainHooks()


def train(cfg: Config, workdir, resume: bool = False, data_root=None, progress: bool = True,
          stop_after: int | None = None, devices=None, resume_from: str = "latest",
          report=None, tensorboard: bool | None = None,
          hooks: TrainHooks | None = None) -> dict:
    """Train ``cfg`` into ``workdir``; returns ``{"history", "best_epoch", "best_val", ...}``.

    ``resume``: continue from the latest checkpoint. Without it, a folder that already holds
    checkpoints is refused. ``stop_after``: stop (as if interrupted) after that many epochs
    of this call. ``devices``: see ``train_devices`` (default one; ``"auto"``, what
    ``bin/train.py`` passes, two on a CPU with two cores; several give the same result up to
    float32 rounding, and each ``metrics.jsonl`` row records the count). ``resume_from``:
    ``"latest"`` or ``"best"`` (when the latest checkpoint is damaged). The folder is
    locked for the duration (``RunDir.lock``).
    ``report(line)``: called with the one-line data summary of the train and validation
    splits and each data warning (``kagt_jax.data.report``). ``tensorboard``: also write
    TensorBoard event files under ``workdir/tb`` (``training.events``; None: when
    tensorboardX is installed). ``hooks``: ``TrainHooks``.
    """
    validate_config(cfg)  # before anything is written
    opts = TrainOptions(resume, data_root, progress, stop_after, devices, resume_from, report,
                        hooks or TrainHooks())
    run = RunDir(workdir)
    if resume and not (run.path / "config.json").is_file():  # before the lock makes a folder
        raise CheckpointError(f"cannot resume {run.path}: it holds no run (no config.json); "
                              "drop --resume to start one")
    run.lock()
    events = EventLog(run.path / "tb", tensorboard)
    try:
        return _train(cfg, run, opts, events)
    finally:
        events.close()
        run.close()


def _report_data(report, *splits) -> None:
    for s in splits:
        if s.report:
            report(summary_line(s.report))
            for w in s.report["warnings"]:
                report(f"warning: {w}")


def _train(cfg: Config, run: RunDir, opts: TrainOptions, events: EventLog) -> dict:
    fault = opts.hooks.after_write or (lambda point, epoch: None)
    ctx = setup(cfg, opts.data_root, opts.devices)
    train_s, val_s, n_steps = ctx.train, ctx.val, ctx.steps
    if opts.report is not None:
        _report_data(opts.report, train_s, val_s)
    start, state, history, best = open_run(cfg, run, init_state(cfg, n_steps, tx=ctx.tx),
                                           opts.resume,
                                           opts.resume_from, opts.report)
    state = jax.tree_util.tree_map(jnp.asarray, state)  # restored host arrays to the device
    programs, dtrain, dval = ctx.programs, ctx.dtrain, ctx.dval
    loss_root = seed_keys(cfg.train.seed)[1]
    alpha = jnp.asarray(cfg.train.alpha, jnp.float32)
    recompute = cfg.train.also_recompute and cfg.train.bn_eval == "running"
    best_val_recompute = min((h["val_loss_recompute"] for h in history
                              if "val_loss_recompute" in h), default=math.inf)
    bar = Progress(cfg.train.epochs, opts.progress, start=start)
    t_run = time.perf_counter()
    end = cfg.train.epochs if opts.stop_after is None else min(cfg.train.epochs,
                                                               start + opts.stop_after)
    if start < end:
        bar.compiling(f"the {cfg.model.variant} training and validation programs",
                      jax.config.jax_compilation_cache_dir)
    try:
        for epoch in range(start, end):
            t0 = time.perf_counter()
            check = (lambda ls, e=epoch:
                     check_finite(ls.loss, e, n_steps, kept=lambda: kept_message(run)))
            state, losses, val, took = train_epoch(ctx, state, epoch, alpha, loss_root, check)
            variables = state.variables
            val_loss = float(val)
            if not math.isfinite(val_loss):
                raise TrainingDiverged(f"non-finite validation loss at epoch {epoch}; training "
                                       f"stopped, {kept_message(run)}")
            improved = val_loss < best["val_loss"]
            if recompute:
                stats = programs.population_stats(variables, dtrain, ctx.stats_plan)
                v_re = {"params": state.params, "batch_stats": stats}
                val_re = float(validate(programs, v_re, val_s, dval, cfg))
                if val_re < best_val_recompute:
                    best_val_recompute = val_re
                    save_variables_npz(run.path / "best_recompute.npz", v_re)
            row = history_row(cfg, epoch, losses, val_loss, train_s.num_windows, took,
                              time.perf_counter() - t0, improved, len(ctx.devices))
            if recompute:
                row["val_loss_recompute"] = val_re
            # The epoch's writes (docs/decisions.md, "Checkpoints the way orbax documents
            # them"): commit the previous epoch's save (done in the background while this
            # epoch trained), best.json if it is the best, this epoch's row, then start this
            # epoch's save (the latest one is saved whenever the best improves too, so the
            # best epoch is never newer than the latest checkpoint). Orbax prunes by its
            # policy once a save completes.
            committed = run.commit()
            fault("checksums", epoch)
            if committed and committed[-1] == best["epoch"]:
                run.write_best(best)
            fault("best_json", epoch)
            run.append_history(row)
            events.write(row)
            fault("metrics_row", epoch)
            if improved:
                best = {"epoch": epoch, "val_loss": val_loss}
            if improved or (epoch + 1) % cfg.train.checkpoint_every == 0 or epoch + 1 == end:
                run.save(epoch, state, val_loss)
            fault("saved", epoch)
            history.append(row)
            bar.update(row)
            if opts.hooks.on_epoch is not None:
                opts.hooks.on_epoch(row)
    finally:  # the save in flight is complete and valid: commit it, stopped or not
        bar.close()
        if run.commit() and best["epoch"] == run.latest_epoch():
            run.write_best(best)
    return {"history": history, "best_epoch": best["epoch"], "best_val": best["val_loss"],
            "workdir": str(run.path), "wall_s": time.perf_counter() - t_run,
            "devices": len(ctx.devices), "state": state}


def default_workdir(cfg: Config) -> str:
    return f"runs/{RunName.of(cfg)}"
