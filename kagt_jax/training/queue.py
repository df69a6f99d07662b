"""The run queue: many training runs, N at a time, each its own ``bin/train.py`` process.

A run is a ``RunSpec``: a config (a ``configs/*.toml`` path or a ``Config``) with the scene,
seed and, optionally, alpha replaced. ``run_queue(specs, runs_root, results_root, workers)``
trains every spec that is not finished yet, ``workers`` at a time (default: the cores this
process may use), each as a ``bin/train.py`` process pinned to one core (``taskset``) with
its run folder ``<runs_root>/<name>`` and log ``<runs_root>/.queue/<name>.log`` (the queue's
own files live in the hidden ``.queue/``, so ``bin/eval.py --run <runs_root>/*`` sees only
run folders):

- finished runs are skipped: with ``results_root``, a run is finished when
  ``<results_root>/<name>/result.json`` exists (the committed results, ``kagt_repro.results``;
  a run is exported there as soon as it ends); without, when its run folder holds all epochs;
- an interrupted run continues from its latest checkpoint (``--resume``);
- a failed run is recorded in ``<runs_root>/.queue/<name>.failed`` (its error line) and does not
  stop the others; it is retried by the next ``run_queue`` call.

``status(specs, ...)`` reads the same state from disk, so another process can show it
(``status_table``): done, running (epoch k of n), partial (interrupted), failed (with the
error), queued. On one CPU core a solo run is faster than a vmapped group of members
(docs/decisions.md, "Throughput"), so each worker trains one run at a time.

Where the processes run is the backend's business (``kagt_jax.training.backends``): this
machine's cores (``backend="local"``, the default) or one Ray task per run on a cluster
(``backend="ray"``, ``address=``; the optional ``cluster`` extra). The guarantees above are
the queue's, so they hold on both.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from kagt_jax.config import Config, load_config
from kagt_jax.errors import UserError
from kagt_jax.names import RunName
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.backends import make_backend, pid_file_alive


@dataclass(frozen=True)
class RunSpec:
    config: str | Config  # a configs/*.toml (or run config.json) path, or a Config
    scene: str | None = None
    seed: int | None = None
    tag: str | None = None
    alpha: float | None = None
    # ``model`` and ``train`` fields set over the config's, as ``(name, value)`` pairs
    # (hashable), e.g. the trainer a table's committed runs had: ``(("packing", "buckets"),)``
    model: tuple = ()
    train: tuple = ()

    def cfg(self) -> Config:
        c = self.config if isinstance(self.config, Config) else load_config(self.config)
        if self.model:
            c = c.replace(model=dict(self.model))
        train = dict(self.train)
        train.update({k: v for k, v in (("seed", self.seed), ("alpha", self.alpha))
                      if v is not None})
        return c.replace(**({"scene": self.scene} if self.scene else {}), train=train)

    @property
    def name(self) -> str:
        return str(RunName.of(self.cfg(), self.tag))


def _epochs_done(workdir: Path) -> int:
    p = workdir / "metrics.jsonl"
    if not p.is_file():
        return 0
    return sum(1 for line in p.read_text().splitlines() if line.strip())


def run_finished(workdir: Path, cfg: Config) -> bool:
    """A run folder that holds every epoch of its schedule and a best checkpoint."""
    return (_epochs_done(workdir) >= cfg.train.epochs and (workdir / "best.json").is_file()
            and (workdir / "checkpoints").is_dir())


def _qfile(runs_root: Path, name: str, kind: str, create: bool = True) -> Path:
    """The queue's own file ``<runs_root>/.queue/<name>.<kind>`` (log, pid, failed)."""
    d = Path(runs_root) / ".queue"
    if create:
        d.mkdir(parents=True, exist_ok=True)
    return d / f"{name}.{kind}"


def status(specs, runs_root, results_root=None) -> dict[str, str]:
    """``{name: "done" | "running (epoch k/n)" | "partial (epoch k/n)" | "failed: ..." |
    "queued"}`` from what is on disk."""
    runs_root = Path(runs_root)
    out = {}
    for s in specs:
        name, cfg = s.name, s.cfg()
        wd = runs_root / name
        n = cfg.train.epochs
        done = (Path(results_root) / name / "result.json").is_file() if results_root else \
            run_finished(wd, cfg)
        pidf = _qfile(runs_root, name, "pid", create=False)
        failf = _qfile(runs_root, name, "failed", create=False)
        if done:
            out[name] = "done"
        elif pid_file_alive(pidf):
            out[name] = f"running (epoch {_epochs_done(wd)}/{n})"
        elif failf.is_file():
            out[name] = f"failed: {failf.read_text().strip()}"
        elif _epochs_done(wd):
            out[name] = f"partial (epoch {_epochs_done(wd)}/{n})"
        else:
            out[name] = "queued"
    return out


def status_table(st: dict[str, str], best: dict[str, float] | None = None) -> str:
    """A plain-text table of ``status`` (and best validation NLL where known)."""
    w = max([len(k) for k in st] + [4])
    lines = [f"{'run':<{w}}  {'best val':>9}  status", "-" * (w + 30)]
    for k, v in st.items():
        b = (best or {}).get(k)
        lines.append(f"{k:<{w}}  {'' if b is None else f'{b:9.4f}':>9}  {v}")
    counts: dict[str, int] = {}
    for v in st.values():
        key = v.split(" ")[0].rstrip(":")
        counts[key] = counts.get(key, 0) + 1
    lines.append(", ".join(f"{c} {k}" for k, c in sorted(counts.items())))
    return "\n".join(lines)


def best_vals(specs, runs_root) -> dict[str, float]:
    out = {}
    for s in specs:
        p = Path(runs_root) / s.name / "best.json"
        if p.is_file():
            try:
                out[s.name] = float(json.loads(p.read_text())["val_loss"])
            except (ValueError, KeyError):
                pass
    return out


def _last_error(log: Path) -> str:
    try:
        lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        return "no log"
    errs = [x for x in lines if x.startswith("error:") or "Error" in x]
    return (errs or lines or ["(empty log)"])[-1][:200]


def run_queue(specs, runs_root="runs/study", results_root="results/runs", workers=None,
              log=print, samples: int = 20, seed: int = 0, poll_s: float = 2.0,
              table_every_s: float | None = 300.0, export=None,
              env: dict | None = None, backend="local", address: str | None = None,
              ) -> dict[str, str]:
    """Train (and, with ``results_root``, export) every spec not finished yet; returns the
    final ``status``. ``table_every_s``: log the status table that often (None: never).
    ``export(run_dir, results_root, tag, samples, seed) -> Path`` writes a finished run's
    committed folder (``kagt_repro.results.export_run``); needed with ``results_root``.
    ``env``: variables added to the workers' environment (this process's stays as it is).
    ``backend``: a name of ``kagt_jax.training.backends.BACKENDS`` (``"local"``: ``workers``
    processes on this machine; ``"ray"``: one Ray task per run on the cluster at ``address``,
    with ``runs_root`` a folder every node shares) or a backend object.

    A run that another queue on the same ``runs_root`` is training (its pid file names a live
    process) is skipped, checked again just before each start, so two queues over
    overlapping runs never train one run twice."""
    if results_root and export is None:
        raise UserError("run_queue with a results_root needs export= (e.g. "
                         "kagt_repro.results.export_run)")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise UserError("two specs give the same run name; give them different tags")
    loaded_commit()  # fix the commit the exports will name: the code this queue runs now
    runs_root = Path(runs_root).absolute()  # a remote node must get the same, full path
    runs_root.mkdir(parents=True, exist_ok=True)
    before = status(specs, runs_root, results_root)
    todo = [s for s in specs if before[s.name] != "done"]
    own = isinstance(backend, str)
    be = make_backend(backend, workers, address) if own else backend
    try:
        log(f"{len(specs) - len(todo)} of {len(specs)} runs already done; {len(todo)} to run "
            f"with {be.capacity()} worker(s)" + ("" if be.name == "local" else f" ({be.name})"))
        return _drain(todo, specs, runs_root, results_root, be, log, samples, seed, poll_s,
                      table_every_s, export, env)
    finally:
        if own:
            be.close()


def _drain(todo, specs, runs_root, results_root, be, log, samples, seed, poll_s,
           table_every_s, export, env) -> dict[str, str]:
    running: dict = {}  # spec name -> (spec, handle, start time)
    last_table = time.time()
    while todo or running:
        while todo and len(running) < be.capacity():
            spec = todo.pop(0)
            now = status([spec], runs_root, results_root)[spec.name]
            if now == "done" or now.startswith("running"):
                log(f"skip {spec.name}: {now} in another queue")
                continue
            spec_file = _qfile(runs_root, spec.name, "config.json")
            spec_file.write_text(json.dumps(spec.cfg().to_dict(), indent=2))
            _qfile(runs_root, spec.name, "failed").unlink(missing_ok=True)
            h = be.start(spec.name, runs_root / spec.name, spec_file,
                         _qfile(runs_root, spec.name, "log"),
                         _qfile(runs_root, spec.name, "pid"), env)
            running[spec.name] = (spec, h, time.time())
            log(f"start {spec.name}{be.location(h)}")
        time.sleep(poll_s)
        for name in list(running):
            spec, h, t0 = running[name]
            got = be.poll(h)
            if got is None:
                continue
            del running[name]
            rc, err = got
            _qfile(runs_root, name, "pid").unlink(missing_ok=True)
            if rc != 0:
                logp = _qfile(runs_root, name, "log")
                err = f"exit {rc}: {err or _last_error(logp)} (log: {logp})"
                _qfile(runs_root, name, "failed").write_text(err + "\n")
                log(f"FAILED {name}: {err}")
                continue
            msg = f"done {name} in {time.time() - t0:.0f} s"
            if results_root:
                dest = export(runs_root / name, results_root, spec.tag, samples, seed)
                msg += f" -> {dest}"
            log(msg)
        if table_every_s is not None and time.time() - last_table >= table_every_s:
            last_table = time.time()
            log(status_table(status(specs, runs_root, results_root),
                             best_vals(specs, runs_root)))
    return status(specs, runs_root, results_root)
