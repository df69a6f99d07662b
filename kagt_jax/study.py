"""Multi-run studies: a resumable queue of training runs, N at a time, each pinned to a core.

A run is ``RunSpec(config_path, scene, seed, tag)``. ``run_queue`` trains every spec whose
results folder (``results/runs/<name>/result.json``, see ``kagt_jax.results``) does not exist
yet, ``workers`` at a time, each as its own ``bin/train.py`` process pinned to one core
(``taskset``) with its run folder under ``runs_root``; an interrupted run continues from its
latest checkpoint (``--resume``). A finished run is exported to ``results_root`` right away,
so a study survives the machine and continues where it stopped.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .config import REPO_ROOT, load_config
from .results import export_run, run_folder_name


@dataclass(frozen=True)
class RunSpec:
    config: str  # a configs/*.toml path
    scene: str
    seed: int
    tag: str | None = None

    def cfg(self):
        c = load_config(self.config)
        return c.replace(scene=self.scene, train={"seed": self.seed})

    @property
    def name(self) -> str:
        return run_folder_name(self.cfg(), self.tag)


def status(specs, runs_root, results_root) -> dict[str, str]:
    """``{name: "done" | "partial (epoch k)" | "queued"}``."""
    out = {}
    for s in specs:
        if (Path(results_root) / s.name / "result.json").is_file():
            out[s.name] = "done"
        elif (Path(runs_root) / s.name / "metrics.jsonl").is_file():
            n = sum(1 for _ in open(Path(runs_root) / s.name / "metrics.jsonl"))
            out[s.name] = f"partial (epoch {n})"
        else:
            out[s.name] = "queued"
    return out


def _command(spec: RunSpec, workdir: Path, core: int | None) -> list[str]:
    cmd = [sys.executable, str(REPO_ROOT / "bin" / "train.py"), "--config", spec.config,
           "--scene", spec.scene, "--seed", str(spec.seed), "--workdir", str(workdir), "--quiet"]
    if (workdir / "ckpt" / "latest").is_dir():
        cmd.append("--resume")
    elif workdir.exists():
        shutil.rmtree(workdir)  # started but never checkpointed: start over
    if core is not None and shutil.which("taskset"):
        cmd = ["taskset", "-c", str(core)] + cmd
    return cmd


def run_queue(specs, runs_root="runs/study", results_root="results/runs", workers=None,
              log=print, samples: int = 20, seed: int = 0) -> dict[str, str]:
    """Train and export every spec not yet in ``results_root``; returns the final status."""
    workers = workers or os.cpu_count() or 1
    runs_root, results_root = Path(runs_root), Path(results_root)
    todo = [s for s in specs if not (results_root / s.name / "result.json").is_file()]
    log(f"{len(specs) - len(todo)} of {len(specs)} runs already done; {len(todo)} to run "
        f"with {workers} worker(s)")
    free = list(range(workers))
    running: dict = {}
    failed: dict[str, str] = {}
    while todo or running:
        while todo and free:
            spec = todo.pop(0)
            core = free.pop(0)
            wd = runs_root / spec.name
            wd.parent.mkdir(parents=True, exist_ok=True)
            logf = open(runs_root / f"{spec.name}.log", "a")
            p = subprocess.Popen(_command(spec, wd, core if workers > 1 else None),
                                 stdout=logf, stderr=subprocess.STDOUT, cwd=REPO_ROOT)
            running[p] = (spec, core, logf, time.time())
            log(f"start {spec.name} on core {core}")
        time.sleep(5)
        for p in [p for p in running if p.poll() is not None]:
            spec, core, logf, t0 = running.pop(p)
            logf.close()
            free.append(core)
            if p.returncode != 0:
                failed[spec.name] = f"exit {p.returncode} (see {runs_root}/{spec.name}.log)"
                log(f"FAILED {spec.name}: {failed[spec.name]}")
                continue
            dest = export_run(runs_root / spec.name, results_root, spec.tag, samples, seed)
            log(f"done {spec.name} in {time.time() - t0:.0f} s -> {dest}")
    st = status(specs, runs_root, results_root)
    st.update({k: f"failed: {v}" for k, v in failed.items()})
    return st
