"""Opening a run folder for training: a fresh start, or a resume that repairs an interrupted
run to its last committed checkpoint (docs/decisions.md, "Checkpoints the way orbax
documents them").

A checkpoint is committed by its checksum file (``kagt_jax.training.rundir``); rows of
``metrics.jsonl`` after the newest committed checkpoint, and checkpoints an interrupted
process left uncommitted, are undone here, so ``loop.train`` continues exactly as if it had
never stopped.
"""

from __future__ import annotations

import math

from kagt_jax.config import Config
from kagt_jax.errors import UserError
from kagt_jax.training.rundir import CheckpointError, RunDir

NO_BEST = {"epoch": -1, "val_loss": math.inf}


def kept_message(run: RunDir) -> str:
    """What a stopped run keeps, for its error message."""
    e = max(run.epochs() + run.pending, default=None)  # a save in flight is committed on exit
    if e is None:
        return "no checkpoint had been committed yet"
    return (f"the checkpoint of the last good epoch ({e}) is kept in "
            f"{run.path}/checkpoints/{e}")


def best_of(rows: list[dict]) -> dict:
    """The training loop's rule over ``rows``: the first epoch of the lowest val loss."""
    best = dict(NO_BEST)
    for h in rows:
        if h["val_loss"] < best["val_loss"]:
            best = {"epoch": h["epoch"], "val_loss": h["val_loss"]}
    return best


def resume_run(run: RunDir, like, resume_from: str = "latest"):
    """Bring an interrupted run folder to a consistent state and restore it.

    Uncommitted checkpoints are deleted; the state is restored from the newest committed
    checkpoint (``resume_from="best"``: from the best one up to it, for a damaged newest
    one), verified; the history is cut to that epoch and its best epoch recomputed, and
    every other checkpoint is deleted (orbax's policy would prune them at the next save).
    ``like``: the restore template. Returns ``(epoch, state, history, best)``.
    """
    run.check_layout()
    rows = run.read_history()
    run.drop_uncommitted()  # saved by a process that died before committing them
    have = run.epochs()
    if not have:
        raise CheckpointError(
            f"cannot resume {run.path}: it holds no committed checkpoint (checkpoints/ is "
            f"missing or empty; metrics.jsonl has {len(rows)} epoch(s)); start again with a "
            "new --workdir (or delete this one)")
    newest = have[-1]
    best_up = best_of([h for h in rows if h["epoch"] <= newest])
    target = newest if resume_from == "latest" else best_up["epoch"]
    try:
        _, state = run.restore(like, target)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{_intact_hint(run, target, best_up['epoch'])}") from None
    history = [h for h in rows if h["epoch"] <= target]
    best = best_of(history)
    if best["epoch"] >= 0 and best["epoch"] not in have:
        raise CheckpointError(
            f"cannot resume {run.path}: checkpoints/{best['epoch']} (the best epoch in "
            "metrics.jsonl) is missing; start again with a new --workdir")
    run.keep_only([e for e in have if e <= target])
    run.write_history(history)
    if best["epoch"] >= 0:
        run.write_best(best)
    else:
        (run.path / "best.json").unlink(missing_ok=True)
    return target, state, history, best


def _intact_hint(run: RunDir, target: int, best: int) -> str:
    if best == target or best < 0:
        return ""
    try:
        run.verify(best)
    except CheckpointError:
        return ""
    return (f"; checkpoints/{best} (the best epoch) is intact: continue from epoch {best} "
            "with --resume --resume-from best")


def _config_changes(saved: Config, cfg: Config) -> list[str]:
    old, new = saved.to_dict(), cfg.to_dict()
    diff = [f"{sec}.{k}" for sec in ("data", "model", "train")
            for k, v in old[sec].items() if new[sec][k] != v]
    return (["scene"] if saved.scene != cfg.scene else []) + diff


def open_run(cfg: Config, run: RunDir, state, resume: bool, resume_from: str = "latest",
             report=None):
    """Start ``run`` for ``cfg`` or resume it: ``(start_epoch, state, history, best)``.

    A folder that already holds a run is refused without ``resume``, and with a config that
    differs from its ``config.json``; a run killed before its first checkpoint was committed
    (at most epoch 0's row written) starts again from epoch 0 in the same folder (``report``
    says so); otherwise ``resume_run``. ``state`` is the fresh state (and the restore
    template)."""
    run.check_layout()
    has_config = (run.path / "config.json").is_file()
    started = has_config and (run.read_history() or run.all_epochs())
    if not (started or (resume and has_config)):
        run.write_config(cfg)
        run.write_history([])
        return 0, state, [], dict(NO_BEST)
    if not resume:
        raise FileExistsError(f"{run.path} already holds a run; continue it (--resume, or "
                              "resume=True in Python) or choose another folder")
    saved = run.read_config()
    if saved.to_dict() != cfg.to_dict():
        raise UserError(f"{run.path}: --resume with a config that differs from the run's "
                         f"config.json ({', '.join(_config_changes(saved, cfg))})")
    if run.epochs() or len(run.read_history()) > 1:
        last, state, history, best = resume_run(run, state, resume_from)
        return last + 1, state, history, best
    # Nothing was committed (killed before epoch 0's checkpoint was committed): whatever
    # checkpoint exists is uncommitted; start from epoch 0 in the same folder.
    run.keep_only(())
    run.write_history([])
    (run.path / "best.json").unlink(missing_ok=True)
    if report is not None:
        report(f"{run.path}: no epoch was committed yet; starting from epoch 0 in this folder")
    return 0, state, [], dict(NO_BEST)


__all__ = ["NO_BEST", "best_of", "kept_message", "open_run", "resume_run"]
