"""Run folders and their orbax checkpoints.

A run folder holds ``config.json`` (the full Config), ``format.json`` (the folder's format and
the config its checkpoints were trained with), ``metrics.jsonl`` (one row per epoch),
``best.json`` (best epoch and validation loss) and ``checkpoints/<epoch>``: one orbax
``CheckpointManager`` whose checkpoints hold two items, ``state`` (the train state,
``steps.TrainState``: ``step``, ``params``, ``opt_state``, ``batch_stats``) and ``meta``
(JSON: epoch, validation loss), with the validation loss as orbax's metric. Orbax decides
what is kept (``preservation_policy``: the two newest and the two best), saves in the
background, and prunes once a save completes. ``checksums/<epoch>.json`` holds the SHA-256
of every file of a checkpoint (orbax keeps none of the array bytes); it is written once the
save has completed, and **writing it commits the checkpoint**: only committed checkpoints
are restored, and ``resume`` deletes the ones an interrupted process left uncommitted
(docs/decisions.md, "Checkpoints the way orbax documents them"). ``lock()`` makes one
trainer the folder's only writer.

Folders of formats 1-2 (``ckpt/latest/<epoch>`` and ``ckpt/best/<epoch>``) are refused with
the command that moves them into this layout (``scripts/migrate_runs.py``).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from kagt_jax.config import Config, config_from_json, load_json_config
from kagt_jax.training.checkpoint_spec import (  # noqa: F401 (state_template: the API)
    CheckpointError,
    abstract,
    check_fits,
    first_line,
    preservation_policy,
    rank,
    state_template,
)
from kagt_jax.training.variables import load_variables_npz


class RunLocked(FileExistsError):
    """Another live process holds the run folder's lock."""


# format.json: 2 = every checkpoint has a checksum file and the trained config is recorded;
# 3 = one CheckpointManager (checkpoints/<epoch>, items state and meta).
FORMAT_FILE = "format.json"
FORMAT_VERSION = 3
CKPT = "checkpoints"


def _config_diff(old: dict, new: dict, prefix: str = "") -> list[str]:
    """``["model.reshape: 'transpose' (trained with 'reference')", ...]``."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _config_diff(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: {b!r} (trained with {a!r})")
    return out


def digest(folder: Path) -> dict[str, str]:
    """``{relative path: SHA-256}`` of every file below ``folder``."""
    out = {}
    for f in sorted(folder.rglob("*")):
        if f.is_file():
            h = hashlib.sha256()
            with open(f, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    h.update(block)
            out[str(f.relative_to(folder))] = h.hexdigest()
    return out


class RunDir:
    def __init__(self, path):
        self.path = Path(path).resolve()
        self._mgr: ocp.CheckpointManager | None = None
        self._lock = None
        self._pending: list[int] = []  # saves in flight, committed by commit()

    # -- the lock
    def lock(self) -> None:
        """Take the folder's exclusive lock (``.lock``, an ``flock``: released by the OS when
        the process dies, so a ``kill -9`` leaves no stale lock). Raises ``RunLocked`` naming
        the holder's pid when another process has it."""
        import fcntl

        self.path.mkdir(parents=True, exist_ok=True)
        f = open(self.path / ".lock", "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            holder = f.read().strip() or "unknown"
            f.close()
            raise RunLocked(f"{self.path} is in use by another trainer (pid {holder}); wait "
                            "for it to finish or choose another --workdir") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._lock = f

    def unlock(self) -> None:
        if self._lock is not None:
            self._lock.close()  # closing releases the flock
            self._lock = None

    # -- config and logs
    def write_config(self, cfg: Config) -> None:
        """``config.json`` and ``format.json``: the folder's format version and the config
        its checkpoints are trained with, against which ``read_config`` checks config.json."""
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        (self.path / FORMAT_FILE).write_text(json.dumps(
            {"format": FORMAT_VERSION, "config": cfg.to_dict()}, indent=1))

    def format_version(self) -> int:
        """1 for a folder written before ``format.json`` existed (no checksum guarantee)."""
        p = self.path / FORMAT_FILE
        if not p.is_file():
            return 1
        try:
            return int(json.loads(p.read_text())["format"])
        except (ValueError, KeyError, TypeError):
            raise CheckpointError(f"{p}: damaged (not the run folder's format record)") from None

    def read_config(self) -> Config:
        """The run's config; a ``CheckpointError`` naming the changed keys when config.json
        differs from the config the run was trained with (``format.json``)."""
        p = self.path / "config.json"
        if not p.is_file():
            raise FileNotFoundError(f"{self.path} is not a run folder (no config.json)")
        cfg = load_json_config(p)
        f = self.path / FORMAT_FILE
        if f.is_file():
            trained = json.loads(f.read_text()).get("config")
            if isinstance(trained, dict):  # as today's code reads it: later fields' defaults
                trained = json.loads(json.dumps(config_from_json(trained, str(f)).to_dict()))
            now = json.loads(json.dumps(cfg.to_dict()))  # tuples as JSON lists
            if trained != now:
                diff = _config_diff(trained or {}, now)
                raise CheckpointError(
                    f"{p} was edited after the run was trained: {'; '.join(diff)}. The "
                    f"checkpoints belong to the config in {f}; restore config.json from it "
                    "(or train a new run with the new config)")
        return cfg

    def read_history(self) -> list[dict]:
        p = self.path / "metrics.jsonl"
        if not p.is_file():
            return []
        return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]

    def write_history(self, history: list[dict]) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "metrics.jsonl").write_text("".join(json.dumps(h) + "\n" for h in history))

    def append_history(self, row: dict) -> None:
        with open(self.path / "metrics.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")

    def read_best(self) -> dict | None:
        p = self.path / "best.json"
        return json.loads(p.read_text()) if p.is_file() else None

    def write_best(self, info: dict) -> None:
        tmp = self.path / "best.json.tmp"
        tmp.write_text(json.dumps(info))
        tmp.replace(self.path / "best.json")

    # -- checkpoints (format 3: one orbax CheckpointManager, ``checkpoints/<epoch>``)
    @property
    def manager(self) -> ocp.CheckpointManager:
        """The run's one ``CheckpointManager``: items ``state`` (the train state) and ``meta``
        (JSON: epoch, validation loss); ``preservation_policy()`` decides what it keeps."""
        if self._mgr is None:
            self._mgr = ocp.CheckpointManager(
                self.path / CKPT,
                item_handlers={"state": ocp.StandardCheckpointHandler(),
                               "meta": ocp.JsonCheckpointHandler()},
                options=ocp.CheckpointManagerOptions(
                    best_fn=rank, best_mode="min", preservation_policy=preservation_policy(),
                    enable_async_checkpointing=True, create=True,
                    cleanup_tmp_directories=True))
        return self._mgr

    def save(self, epoch: int, state, val_loss: float) -> None:
        """Start saving ``state`` as ``checkpoints/<epoch>`` in the background (orbax's
        asynchronous save; a host copy is taken first, so the next update may reuse the
        state's buffers). The save before it is committed first (``commit``)."""
        self.commit()
        if epoch in self.all_epochs():
            self.delete(epoch)  # a leftover of an interrupted run
        host = jax.tree_util.tree_map(np.array, state)
        meta = {"epoch": int(epoch), "val_loss": float(val_loss), "format": FORMAT_VERSION}
        self.manager.save(epoch, args=ocp.args.Composite(
            state=ocp.args.StandardSave(host), meta=ocp.args.JsonSave(meta)),
            metrics={"val_loss": float(val_loss), "epoch": int(epoch)})
        self._pending.append(epoch)

    def commit(self) -> list[int]:
        """Complete the save in flight and write its checksum: from here on it counts
        (``epochs``). Returns the epochs committed by this call."""
        if not self._pending:
            return []
        self.manager.wait_until_finished()
        done = [e for e in self._pending if self._ckpt_dir(e).is_dir()]
        for e in done:
            self._write_checksum(e)
        self._pending = []
        on_disk = set(self.all_epochs())
        for f in (self.path / "checksums").glob("*.json"):
            if f.stem.isdigit() and int(f.stem) not in on_disk:
                f.unlink()  # of a checkpoint orbax's policy has pruned
        return done

    @property
    def pending(self) -> list[int]:
        """The epochs whose save is in flight (committed by ``commit`` or ``close``)."""
        return list(self._pending)

    def all_epochs(self) -> list[int]:
        """Every checkpoint on disk, committed or not."""
        if not (self.path / CKPT).is_dir():
            return []
        self.manager.reload()
        return sorted(self.manager.all_steps())

    def epochs(self) -> list[int]:
        """The committed checkpoints (those with a checksum file), oldest first."""
        return [e for e in self.all_epochs() if self._sums_file(e).is_file()]

    def latest_epoch(self) -> int | None:
        e = self.epochs()
        return e[-1] if e else None

    def delete(self, epoch: int) -> None:
        self.manager.delete(epoch)
        self._sums_file(epoch).unlink(missing_ok=True)

    def drop_uncommitted(self) -> list[int]:
        """Delete the checkpoints an interrupted process left without a checksum (its save
        had not been committed); returns their epochs."""
        gone = [e for e in self.all_epochs() if not self._sums_file(e).is_file()]
        for e in gone:
            self.delete(e)
        return gone

    def keep_only(self, keep) -> None:
        """Delete every checkpoint whose epoch is not in ``keep``."""
        for e in self.all_epochs():
            if e not in set(keep):
                self.delete(e)

    def _ckpt_dir(self, epoch: int) -> Path:
        return self.path / CKPT / str(epoch)

    def _sums_file(self, epoch: int) -> Path:
        return self.path / "checksums" / f"{epoch}.json"

    def _write_checksum(self, epoch: int) -> None:
        d = self.path / "checksums"
        d.mkdir(exist_ok=True)
        tmp = d / f"{epoch}.json.tmp"
        tmp.write_text(json.dumps(digest(self._ckpt_dir(epoch)), indent=0))
        tmp.replace(self._sums_file(epoch))

    def verify(self, epoch: int) -> None:
        """Raise ``CheckpointError`` if the checkpoint differs from its checksum or has
        none."""
        sums, folder = self._sums_file(epoch), self._ckpt_dir(epoch)
        name = str(folder)
        if not sums.is_file():
            raise CheckpointError(
                f"checkpoint {name} has no checksum file ({sums}), though this run "
                "folder's version writes one with every checkpoint: it cannot be "
                "verified, so it is not loaded (retrain, or resume from another "
                "checkpoint with --resume-from)")
        try:
            want = json.loads(sums.read_text())
        except ValueError:
            raise CheckpointError(f"{sums}: checksum file is damaged") from None
        have = digest(folder)
        changed = sorted(k for k in want if have.get(k) != want[k])
        extra = sorted(set(have) - set(want))
        if changed or extra:
            what = changed[0] if changed else extra[0]
            raise CheckpointError(f"checkpoint {name} is damaged: {what} "
                                  f"{'differs from' if changed else 'is not in'} its checksum "
                                  f"({len(changed)} changed, {len(extra)} unexpected file(s))")

    def restore(self, like, epoch: int | None = None):
        """``(epoch, state)`` of ``checkpoints/<epoch>`` (default: the newest committed),
        verified against its checksum and against the structure of ``like`` (arrays or
        ``jax.ShapeDtypeStruct``s: ``state_template``)."""
        epoch = self.latest_epoch() if epoch is None else epoch
        if epoch is None:
            raise CheckpointError(f"{self.path}: no checkpoint ({CKPT}/ is missing or holds "
                                  "no committed one)")
        name = self._ckpt_dir(epoch)
        if not name.is_dir():
            raise CheckpointError(f"checkpoint {name} is missing (the run folder's "
                                  f"{CKPT}/ holds {self.all_epochs() or 'none'})")
        self.verify(epoch)
        try:
            stored = self.manager.item_metadata(epoch)["state"]
        except Exception:  # noqa: BLE001  unreadable metadata: let the restore decide
            stored = None
        if stored is not None:
            check_fits(name, stored, like)
        try:
            out = self.manager.restore(epoch, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(abstract(like))))
        except Exception as e:  # orbax/tensorstore: missing files, wrong shapes, bad bytes
            raise CheckpointError(f"checkpoint {name} cannot be read for this model config: "
                                  f"{first_line(e)}") from e
        return epoch, out["state"]

    def read_meta(self, epoch: int) -> dict:
        """The ``meta`` item of ``checkpoints/<epoch>`` (``{"epoch", "val_loss", ...}``)."""
        out = self.manager.restore(epoch, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(out["meta"])

    def check_layout(self) -> None:
        """Refuse a folder of formats 1-2 (``ckpt/``, no ``checkpoints/``): it is moved into
        today's layout by ``scripts/migrate_runs.py``."""
        if (self.path / "ckpt").is_dir() and not (self.path / CKPT).is_dir():
            raise CheckpointError(f"{self.path}: a run folder of an older format (ckpt/latest, "
                                  "ckpt/best); move it into today's layout first: python "
                                  f"scripts/migrate_runs.py {self.path}")

    def close(self) -> None:
        """Commit the save in flight, close the manager and release the lock."""
        try:
            self.commit()
        finally:
            if self._mgr is not None:
                self._mgr.close()
                self._mgr = None
            self.unlock()


def load_run_variables(path) -> tuple[Config, dict]:
    """``(config, {'params', 'batch_stats'})`` of a run folder's best checkpoint.

    A committed results folder (``best.npz``, see ``kagt_repro.results``) needs no orbax
    checkpoint; a training run folder is read from its best committed checkpoint
    (``best.json``).
    """
    run = RunDir(path)
    run.check_layout()
    cfg = run.read_config()
    like = state_template(cfg)
    if (run.path / "best.npz").is_file() and not (run.path / CKPT).is_dir():
        v = like.variables
        return cfg, load_variables_npz(run.path / "best.npz", v)
    try:
        best = run.read_best()
        if best is None:
            raise CheckpointError(f"{run.path}: no best checkpoint (best.json is missing: "
                                  "no epoch was committed)")
        _, state = run.restore(like, best["epoch"])
    finally:
        run.close()
    return cfg, {"params": state.params, "batch_stats": state.batch_stats}
