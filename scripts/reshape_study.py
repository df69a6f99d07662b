#!/usr/bin/env python
"""Which TCNN reshape trains better? Trains st_graph with each and compares validation NLL.

    python scripts/reshape_study.py --scene hotel --epochs 60 [--seeds 0]

Model selection only: compares the best *validation* NLL (never test numbers). Each run is
written to runs/reshape-<reshape>-<scene>-s<seed>; an existing run is reused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kagt_jax.config import Config  # noqa: E402
from kagt_jax.training.loop import train  # noqa: E402
from kagt_jax.training.rundir import RunDir  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="hotel")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--seeds", default="0")
    a = p.parse_args()
    rows = []
    for reshape in ("reference", "transpose"):
        for seed in (int(s) for s in a.seeds.split(",")):
            cfg = Config(scene=a.scene).replace(model={"reshape": reshape},
                                                train={"epochs": a.epochs, "seed": seed})
            wd = Path("runs") / f"reshape-{reshape}-{a.scene}-s{seed}"
            best = RunDir(wd).read_best() if (wd / "best.json").is_file() else None
            if best is None or len(RunDir(wd).read_history()) < a.epochs:
                r = train(cfg, wd, resume=(wd / "ckpt").is_dir(), progress=False)
                best = {"epoch": r["best_epoch"], "val_loss": r["best_val"]}
            rows.append((reshape, seed, best["epoch"], best["val_loss"]))
    print(f"scene {a.scene}, {a.epochs} epochs, st_graph, alpha 0.3")
    print(f"{'reshape':<12}{'seed':>6}{'best epoch':>12}{'best val NLL':>14}")
    for r in rows:
        print(f"{r[0]:<12}{r[1]:>6}{r[2]:>12}{r[3]:>14.4f}")


if __name__ == "__main__":
    main()
