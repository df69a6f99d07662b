"""Run folders and orbax checkpoints.

A run folder holds ``config.json`` (the full Config), ``metrics.jsonl`` (one line per epoch),
``best.json`` (best epoch and validation loss) and ``ckpt/latest/<epoch>`` (for resuming) and
``ckpt/best/<epoch>`` (for evaluation), each an orbax checkpoint of the train state
``{"params", "batch_stats", "opt_state", "step"}``, with ``checksums/<which>-<epoch>.json``
(the SHA-256 of every file of that checkpoint, written once the save has completed and
verified on every restore: orbax itself keeps no checksum of the array bytes).

An epoch is committed when its ``metrics.jsonl`` row is written (after its checkpoints and
``best.json``); older checkpoints are pruned only after that, so at any instant the folder
holds a complete checkpoint of the last committed epoch and of the true best one
(``kagt_jax.training.loop`` derives the rest on ``--resume``). ``lock()`` makes one trainer the
folder's only writer.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from kagt_jax.config import Config, config_from_json, load_json_config
from kagt_jax.training.steps import init_state
from kagt_jax.training.variables import load_variables_npz


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged or does not fit the model; names the checkpoint."""


class RunLocked(FileExistsError):
    """Another live process holds the run folder's lock."""


# format.json: 2 = every checkpoint has a checksum file and the trained config is recorded.
FORMAT_FILE = "format.json"
FORMAT_VERSION = 2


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


def _digest(folder: Path) -> dict[str, str]:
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
        self._mgr = {}
        self._lock = None
        self._pending: list[tuple[str, int]] = []  # saves that wait() completes

    def manager(self, which: str) -> ocp.CheckpointManager:
        if which not in self._mgr:
            # max_to_keep=None: pruning is ours, after the epoch is committed (prune()).
            opts = ocp.CheckpointManagerOptions(max_to_keep=None, create=True)
            self._mgr[which] = ocp.CheckpointManager(self.path / "ckpt" / which, options=opts)
        return self._mgr[which]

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
        if f.is_file() and self.format_version() >= 2:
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

    # -- checkpoints
    def save(self, which: str, epoch: int, state) -> None:
        """Start saving ``state`` as ``ckpt/<which>/<epoch>`` (replacing a leftover of that
        epoch from an interrupted run); ``wait()`` completes it and writes its checksum."""
        m = self.manager(which)
        if epoch in self.epochs(which):
            self.delete(which, epoch)
        m.save(epoch, args=ocp.args.StandardSave(state), force=True)
        self._pending.append((which, epoch))

    def epochs(self, which: str) -> list[int]:
        if not (self.path / "ckpt" / which).is_dir():
            return []
        return sorted(self.manager(which).all_steps())

    def latest_epoch(self, which: str) -> int | None:
        e = self.epochs(which)
        return e[-1] if e else None

    def delete(self, which: str, epoch: int) -> None:
        self.manager(which).delete(epoch)
        (self.path / "checksums" / f"{which}-{epoch}.json").unlink(missing_ok=True)

    def prune(self, which: str, keep) -> None:
        """Delete every ``which`` checkpoint whose epoch is not in ``keep``."""
        for e in self.epochs(which):
            if e not in set(keep):
                self.delete(which, e)

    def _ckpt_dir(self, which: str, epoch: int) -> Path:
        return self.path / "ckpt" / which / str(epoch)

    def _write_checksum(self, which: str, epoch: int) -> None:
        d = self.path / "checksums"
        d.mkdir(exist_ok=True)
        tmp = d / f"{which}-{epoch}.json.tmp"
        tmp.write_text(json.dumps(_digest(self._ckpt_dir(which, epoch)), indent=0))
        tmp.replace(d / f"{which}-{epoch}.json")

    def verify(self, which: str, epoch: int) -> None:
        """Raise ``CheckpointError`` if ``ckpt/<which>/<epoch>`` differs from its checksum
        (a checkpoint saved without one, by an older version, is accepted as it is)."""
        sums = self.path / "checksums" / f"{which}-{epoch}.json"
        name = f"{self.path}/ckpt/{which}/{epoch}"
        if not sums.is_file():
            if self.format_version() >= 2:
                raise CheckpointError(
                    f"checkpoint {name} has no checksum file ({sums}), though this run "
                    "folder's version writes one with every checkpoint: it cannot be "
                    "verified, so it is not loaded (retrain, or resume from the other "
                    "checkpoint with --resume-from)")
            return
        try:
            want = json.loads(sums.read_text())
        except ValueError:
            raise CheckpointError(f"{sums}: checksum file is damaged") from None
        have = _digest(self._ckpt_dir(which, epoch))
        changed = sorted(k for k in want if have.get(k) != want[k])
        extra = sorted(set(have) - set(want))
        if changed or extra:
            what = changed[0] if changed else extra[0]
            raise CheckpointError(f"checkpoint {name} is damaged: {what} "
                                  f"{'differs from' if changed else 'is not in'} its checksum "
                                  f"({len(changed)} changed, {len(extra)} unexpected file(s))")

    def restore(self, which: str, like, epoch: int | None = None):
        """``(epoch, state)`` of ``ckpt/<which>/<epoch>`` (default: the newest), verified
        against its checksum and the structure of ``like``."""
        epoch = self.latest_epoch(which) if epoch is None else epoch
        if epoch is None:
            raise CheckpointError(f"{self.path}: no {which!r} checkpoint (ckpt/{which} is "
                                  "missing or empty)")
        self.verify(which, epoch)
        self._check_fits(which, epoch, like)
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
        try:
            state = self.manager(which).restore(epoch, args=ocp.args.StandardRestore(abstract))
        except Exception as e:  # orbax/tensorstore: missing files, wrong shapes, bad bytes
            first = str(e).strip().splitlines()[0][:300] if str(e).strip() else type(e).__name__
            raise CheckpointError(f"checkpoint {self.path}/ckpt/{which}/{epoch} cannot be read "
                                  f"for this model config: {first}") from e
        return epoch, state

    def _check_fits(self, which: str, epoch: int, like) -> None:
        """Compare the checkpoint's stored array shapes (orbax's ``_METADATA``) with ``like``
        before restoring: a model config that does not match its checkpoint is a clear error
        (orbax's own failure leaves tracebacks from its background threads)."""
        meta = self._ckpt_dir(which, epoch) / "default" / "_METADATA"
        try:
            tree = json.loads(meta.read_text())["tree_metadata"]
            stored = {tuple(str(k["key"]) for k in v["key_metadata"]):
                      tuple(v["value_metadata"].get("write_shape") or ())
                      for v in tree.values()}
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return  # no readable metadata: let orbax decide
        key = lambda k: str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k))))
        want = {tuple(key(k) for k in path):
                tuple(getattr(leaf, "shape", ()))
                for path, leaf in jax.tree_util.tree_leaves_with_path(like)}
        name = f"{self.path}/ckpt/{which}/{epoch}"
        missing = sorted(set(want) - set(stored))
        if missing:
            raise CheckpointError(f"checkpoint {name} does not match the run's model config: "
                                  f"it has no {'/'.join(missing[0])} (config.json changed?)")
        for k, shape in want.items():
            if stored[k] != shape:
                raise CheckpointError(
                    f"checkpoint {name} does not match the run's model config: {'/'.join(k)} "
                    f"is {list(stored[k])} in the checkpoint, {list(shape)} for the config "
                    "(config.json changed?)")

    def wait(self) -> None:
        """Complete the pending saves and write their checksums."""
        for m in self._mgr.values():
            m.wait_until_finished()
        for which, epoch in self._pending:
            self._write_checksum(which, epoch)
        self._pending = []

    def close(self) -> None:
        self.wait()
        for m in self._mgr.values():
            m.close()
        self._mgr = {}
        self.unlock()


def load_run_variables(path) -> tuple[Config, dict]:
    """``(config, {'params', 'batch_stats'})`` of a run folder's best checkpoint.

    A committed results folder (``best.npz``, see ``kagt_repro.results``) needs no orbax
    checkpoint; a training run folder is read from ``ckpt/best``.
    """
    run = RunDir(path)
    cfg = run.read_config()
    like = init_state(cfg, steps_per_epoch=1)
    if (run.path / "best.npz").is_file() and not (run.path / "ckpt" / "best").is_dir():
        v = {"params": like["params"], "batch_stats": like["batch_stats"]}
        return cfg, load_variables_npz(run.path / "best.npz", v)
    _, state = run.restore("best", like)
    run.close()
    return cfg, {"params": state["params"], "batch_stats": state["batch_stats"]}
