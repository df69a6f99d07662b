"""Opening a run folder for training: a fresh start, or a resume that repairs an interrupted
run to its last committed epoch (docs/decisions.md, "Crash safety").

An epoch is committed by its ``metrics.jsonl`` row (``kagt_jax.training.rundir``); what an
interrupted run left after its last row (checkpoints, checksums, ``best.json``) is undone or
made to agree here, so ``loop.train`` continues exactly as if it had never stopped.
"""

from __future__ import annotations

import math

from kagt_jax.config import Config
from kagt_jax.training.rundir import CheckpointError, RunDir

NO_BEST = {"epoch": -1, "val_loss": math.inf}


def kept_message(run: RunDir) -> str:
    """What a stopped run keeps, for its error message."""
    e = run.latest_epoch("latest")
    if e is None:
        return "no checkpoint had been written yet"
    return f"the checkpoints of the last good epoch ({e}) are kept in {run.path}/ckpt"


def _other(which: str) -> str:
    return "best" if which == "latest" else "latest"


def resume_run(run: RunDir, like, resume_from: str = "latest"):
    """Bring an interrupted run folder to a consistent state and restore it.

    Derives everything from ``metrics.jsonl`` (an epoch is committed by its row) instead of
    trusting the order of writes: checkpoints of uncommitted epochs are deleted, the state is
    restored from the newest ``ckpt/<resume_from>`` checkpoint (verified), the history is cut
    to that epoch, and the best epoch is recomputed from it, with ``ckpt/best`` and
    ``best.json`` made to agree. Returns ``(epoch, state, history, best)``.
    """
    rows = run.read_history()
    committed = rows[-1]["epoch"] if rows else -1
    for which in ("latest", "best"):
        for e in run.epochs(which):
            if e > committed:
                run.delete(which, e)  # killed after the save, before the metrics row
    have = run.epochs(resume_from)
    if not have:
        other = _other(resume_from)
        hint = (f"continue from ckpt/{other}/{run.epochs(other)[-1]} with --resume "
                f"--resume-from {other}" if run.epochs(other) else
                "start again with a new --workdir (or delete this one)")
        raise CheckpointError(
            f"cannot resume {run.path}: ckpt/{resume_from} holds no checkpoint (metrics.jsonl "
            f"has {len(rows)} epoch(s)); {hint}")
    last = have[-1]
    try:
        _, state = run.restore(resume_from, like, last)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{_intact_hint(run, _other(resume_from))}") from None
    history = [h for h in rows if h["epoch"] <= last]
    best = dict(NO_BEST)
    for h in history:  # the training loop's rule: strictly better
        if h["val_loss"] < best["val_loss"]:
            best = {"epoch": h["epoch"], "val_loss": h["val_loss"]}
    if best["epoch"] >= 0 and best["epoch"] not in run.epochs("best"):
        if best["epoch"] != last:
            raise CheckpointError(
                f"cannot resume {run.path}: ckpt/best/{best['epoch']} (the best epoch in "
                "metrics.jsonl) is missing; start again with a new --workdir")
        run.save("best", last, state)  # the restored state is the best one
        run.wait()
    run.prune("best", [best["epoch"]])
    for e in run.epochs("latest"):
        if e > last:
            run.delete("latest", e)
    run.write_history(history)
    if best["epoch"] >= 0:
        run.write_best(best)
    elif (run.path / "best.json").is_file():
        (run.path / "best.json").unlink()
    return last, state, history, best


def _intact_hint(run: RunDir, other: str) -> str:
    for alt in reversed(run.epochs(other)):
        try:
            run.verify(other, alt)
        except CheckpointError:
            continue
        return (f"; ckpt/{other}/{alt} is intact: continue from epoch {alt} with "
                f"--resume --resume-from {other}")
    return ""


def _config_changes(saved: Config, cfg: Config) -> list[str]:
    old, new = saved.to_dict(), cfg.to_dict()
    diff = [f"{sec}.{k}" for sec in ("data", "model", "train")
            for k, v in old[sec].items() if new[sec][k] != v]
    return (["scene"] if saved.scene != cfg.scene else []) + diff


def open_run(cfg: Config, run: RunDir, state, resume: bool, resume_from: str = "latest",
             report=None):
    """Start ``run`` for ``cfg`` or resume it: ``(start_epoch, state, history, best)``.

    A folder that already holds a run is refused without ``resume``, and with a config that
    differs from its ``config.json``; a run killed before its first row starts again from
    epoch 0 in the same folder (``report`` says so); otherwise ``resume_run``. ``state`` is
    the fresh state (and the restore template)."""
    has_config = (run.path / "config.json").is_file()
    started = has_config and (run.read_history() or run.epochs("latest") or run.epochs("best"))
    if not (started or (resume and has_config)):
        run.write_config(cfg)
        run.write_history([])
        return 0, state, [], dict(NO_BEST)
    if not resume:
        raise FileExistsError(f"{run.path} already holds a run; pass --resume to continue "
                              "it or choose another --workdir")
    saved = run.read_config()
    if saved.to_dict() != cfg.to_dict():
        raise ValueError(f"{run.path}: --resume with a config that differs from the run's "
                         f"config.json ({', '.join(_config_changes(saved, cfg))})")
    if run.read_history():
        last, state, history, best = resume_run(run, state, resume_from)
        return last + 1, state, history, best
    # Nothing was committed (killed before epoch 0's metrics row): whatever checkpoints
    # exist are uncommitted; start from epoch 0 in the same folder.
    for which in ("latest", "best"):
        for e in run.epochs(which):
            run.delete(which, e)
    (run.path / "best.json").unlink(missing_ok=True)
    if report is not None:
        report(f"{run.path}: no epoch was committed yet; starting from epoch 0 in this folder")
    return 0, state, [], dict(NO_BEST)


__all__ = ["NO_BEST", "kept_message", "open_run", "resume_run"]
