#!/usr/bin/env python
"""Two versions of the code, epoch by epoch in one process: a speed change measured (issue 34).

    python bench/code_ab.py REV_A REV_B [--scene hotel] [--variants base,st_graph]
                            [--epochs 8] [--json PATH]

``REV`` is a git revision of this repository, or ``.`` for the working tree. This box's
speed drifts by tens of percent over minutes (a shared host), so two ``bench/train_speed.py``
runs minutes apart do not compare two versions of the code. Here each revision's
``kagt_jax`` is exported (``git archive``; the working tree is copied) into a temporary
folder under a name of its own (``kagt_jax_a``, ``kagt_jax_b``: the package's imports
renamed; its ``assets`` a link to this checkout's), both are imported into this process
and a run of each is compiled (an epoch), then their epochs alternate, each followed by
its validation pass, so drift reaches both alike. Each variant trains with the config's
defaults (the Base with ``alpha = 0``). Printed per variant: the median epoch with
validation of each, the median of the per-pair ratios, and whether the two runs' losses
are the same floats epoch by epoch (a change meant to keep the numerics must print
``same``).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
NAMES = ("kagt_jax_a", "kagt_jax_b")


def export(rev: str, name: str, into: Path) -> str:
    """``rev``'s ``kagt_jax`` as package ``name`` under ``into``; returns the commit (or
    ``working tree``)."""
    dst = into / name
    if rev == ".":
        shutil.copytree(ROOT / "kagt_jax", dst, ignore=shutil.ignore_patterns(
            "assets", "__pycache__"))
        commit = "working tree"
    else:
        commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev],
                                check=True, capture_output=True, text=True).stdout.strip()
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", commit, "kagt_jax",
                              ":(exclude)kagt_jax/assets"], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(into)], input=tar.stdout, check=True)
        (into / "kagt_jax").rename(dst)
    (dst / "assets").symlink_to(ROOT / "kagt_jax" / "assets")
    word = re.compile(r"\bkagt_jax\b")
    for f in dst.rglob("*.py"):
        f.write_text(word.sub(name, f.read_text()))
    return commit


def load_package(name: str, path: Path) -> None:
    """Import the package at ``path`` as ``name`` (its submodules then import by name)."""
    spec = importlib.util.spec_from_file_location(name, path / "__init__.py",
                                                  submodule_search_locations=[str(path)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)


def trainer(name: str, scene: str, variant: str) -> dict:
    """A run of ``variant`` with package ``name``: its setup, state and epoch function."""
    C = importlib.import_module(f"{name}.config")
    L = importlib.import_module(f"{name}.training.loop")
    cfg = C.Config(scene=scene).replace(model={"variant": variant})
    if variant == "base":
        cfg = cfg.replace(train={"alpha": 0.0})
    su = L.setup(cfg)
    alpha = np.float32(cfg.train.alpha)
    root = L.seed_keys(cfg.train.seed)[1]
    run = {"state": L.init_state(cfg, su.steps), "times": [], "losses": []}

    def epoch(e: int) -> None:
        # train_epoch: the trainer's own epoch (updates, statistics, validation), with the
        # same signature at every revision since c78b701 (2026-12-18, before issue 34).
        run["state"], losses, val, _ = L.train_epoch(su, run["state"], e, alpha, root,
                                                     lambda _: None)
        leaves = jax.tree_util.tree_leaves((losses, val))
        run["losses"].append(b"".join(np.asarray(x).tobytes() for x in leaves))

    run["epoch"] = epoch
    return run


def ab(scene: str, variant: str, epochs: int) -> dict:
    runs = [trainer(n, scene, variant) for n in NAMES]
    for r in runs:
        r["epoch"](0)  # compile
    for e in range(1, epochs + 1):
        for r in runs if e % 2 else runs[::-1]:  # alternate who goes first
            t0 = time.perf_counter()
            r["epoch"](e)
            r["times"].append(time.perf_counter() - t0)
    ta, tb = (np.asarray(r["times"]) for r in runs)
    return {"a_s": float(np.median(ta)), "b_s": float(np.median(tb)),
            "ratio_b_over_a": float(np.median(tb / ta)),
            "same_losses": runs[0]["losses"] == runs[1]["losses"],
            "a_epochs_s": ta.tolist(), "b_epochs_s": tb.tolist()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rev_a")
    p.add_argument("rev_b")
    p.add_argument("--scene", default="hotel")
    p.add_argument("--variants", default="base,st_graph")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--json", default=None, metavar="PATH")
    a = p.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="kagt_code_ab_"))
    try:
        commits = [export(r, n, tmp) for r, n in zip((a.rev_a, a.rev_b), NAMES, strict=True)]
        for n in NAMES:
            load_package(n, tmp / n)
        from kagt_jax.provenance import cpu_label
        from kagt_jax.runtime import available_cores

        out = {"machine": f"{platform.machine()}, {jax.devices()[0].platform}, "
                          f"{available_cores()} core(s)", "cpu": cpu_label(),
               "jax": jax.__version__, "scene": a.scene, "epochs": a.epochs,
               "a": commits[0], "b": commits[1], "variants": {}}
        print(f"machine: {out['cpu']}, {out['machine']}, jax {jax.__version__}; scene "
              f"{a.scene}; {a.epochs} alternating epochs each (with validation), after "
              f"compile; A = {commits[0]}, B = {commits[1]}")
        print(f"{'variant':<10}{'A s':>8}{'B s':>8}{'B/A':>8}  losses")
        for v in a.variants.split(","):
            r = ab(a.scene, v, a.epochs)
            out["variants"][v] = r
            print(f"{v:<10}{r['a_s']:>8.3f}{r['b_s']:>8.3f}{r['ratio_b_over_a']:>8.3f}  "
                  f"{'same' if r['same_losses'] else 'differ'}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
