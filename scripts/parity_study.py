#!/usr/bin/env python
"""Training-parity proof: the Base on all five scenes over three seeds, against the reference.

    python scripts/parity_study.py train [--scenes all] [--seeds 0,1,2] [--workers 2]
                                         [--config configs/repro/parity_base.toml] [--tag TAG]
    python scripts/parity_study.py report [--config ...] [--out docs/parity.md]

``export`` rewrites the results folders of finished runs from their run folders;
``reevaluate`` rewrites every ``results/runs/*/result.json`` from its own ``best.npz``
(after a change to evaluation; no run folders needed).
``train`` runs whatever is missing from ``results/runs/`` (resumable, two runs at a time, each
pinned to a core) and exports each finished run there. ``report`` reads ``results/runs/`` and
``shared/reference/social_stgcnn/curves.json`` and writes the table (markdown) and one PNG of
validation curves per scene (``docs/figures/parity_<scene>.png``, needs matplotlib).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kagt_jax.config import SCENES  # noqa: E402


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("what", choices=["train", "report", "status", "export", "reevaluate"])
    p.add_argument("--scenes", default="all")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--config", default="configs/repro/parity_base.toml")
    p.add_argument("--tag", default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--runs-root", default="runs/parity")
    p.add_argument("--results", default="results/runs")
    p.add_argument("--out", default=None, help="report: write the markdown here (else stdout)")
    p.add_argument("--figures", default="docs/figures")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse(argv)
    from kagt_jax.runtime import configure

    configure()
    from kagt_jax.training.queue import RunSpec, run_queue, status
    from kagt_repro.results import export_run

    scenes = list(SCENES) if a.scenes == "all" else a.scenes.split(",")
    seeds = [int(s) for s in a.seeds.split(",")]
    specs = [RunSpec(a.config, sc, sd, a.tag) for sd in seeds for sc in scenes]
    if a.what == "status":
        for k, v in status(specs, a.runs_root, a.results).items():
            print(f"{k:<40} {v}")
        return 0
    if a.what == "export":  # (re)write results/runs/<name> from finished run folders

        for s in specs:
            wd = Path(a.runs_root) / s.name
            rows = (wd / "metrics.jsonl").read_text().splitlines() if wd.is_dir() else []
            if len(rows) == s.cfg().train.epochs:
                print(export_run(wd, a.results, s.tag), flush=True)
        return 0
    if a.what == "reevaluate":
        from kagt_repro.results import reevaluate

        for f in sorted(Path(a.results).iterdir()):
            if (f / "best.npz").is_file():
                print(reevaluate(f), flush=True)
        return 0
    if a.what == "train":
        st = run_queue(specs, a.runs_root, a.results, a.workers, log=lambda m: print(m, flush=True),
                       export=export_run)
        for k, v in st.items():
            print(f"{k:<40} {v}")
        return 0 if all(v == "done" for v in st.values()) else 1
    from kagt_repro.parity import parity_report

    text = parity_report(specs, a.results, a.figures)
    if a.out:
        Path(a.out).write_text(text)
    else:
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
