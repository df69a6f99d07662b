#!/usr/bin/env python
"""Packed rows against bucketed micro-batches, epoch by epoch in one process (issue 34).

    python bench/packing_ab.py [--scene hotel] [--variants base,st_graph] [--epochs 8]
                               [--json PATH]

This box's speed drifts by tens of percent over minutes (a shared host), so two
``bench/train_speed.py`` runs minutes apart do not compare two trainers. Here both
trainers of a variant (``train.packing = "buckets"`` and ``"rows"``, everything else the
config's defaults) are compiled first (an epoch each), then their epochs alternate, each
followed by its validation pass, so drift reaches both alike. Printed per variant: the
median epoch with validation of each, the median of the per-pair ratios, and the slots'
real share of each plan (``bench/epoch_profile.py --plan-only`` prints more of it).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import numpy as np
from epoch_profile import plan_padding  # bench/, this script's folder

from kagt_jax.config import Config
from kagt_jax.provenance import cpu_label
from kagt_jax.runtime import available_cores
from kagt_jax.training.loop import epoch_plan, init_state, run_epoch, seed_keys, setup, validate

PACKINGS = ("buckets", "rows")


def ab(cfg: Config, epochs: int) -> dict:
    alpha = np.float32(cfg.train.alpha)
    root = seed_keys(cfg.train.seed)[1]
    runs = {}
    for pk in PACKINGS:
        c = cfg.replace(train={"packing": pk})
        su = setup(c)
        st = init_state(c, su.steps)
        st, _ = run_epoch(su.programs, st, su.train, su.dtrain, c, 0, alpha, root)  # compile
        jax.block_until_ready(validate(su.programs, st.variables, su.val, su.dval, c))
        runs[pk] = {"cfg": c, "su": su, "state": st, "times": [],
                    "real": plan_padding(su.train, epoch_plan(su.train, c, 1))["real"]}
    for e in range(1, epochs + 1):
        for pk in PACKINGS if e % 2 else PACKINGS[::-1]:  # alternate who goes first
            r = runs[pk]
            su, c = r["su"], r["cfg"]
            t0 = time.perf_counter()
            r["state"], losses = run_epoch(su.programs, r["state"], su.train, su.dtrain, c, e,
                                           alpha, root)
            np.asarray(losses)
            np.asarray(validate(su.programs, r["state"].variables, su.val, su.dval, c))
            r["times"].append(time.perf_counter() - t0)
    tb, tr = (np.asarray(runs[p]["times"]) for p in PACKINGS)
    return {"buckets_s": float(np.median(tb)), "rows_s": float(np.median(tr)),
            "ratio_rows_over_buckets": float(np.median(tr / tb)),
            "buckets_real": runs["buckets"]["real"], "rows_real": runs["rows"]["real"],
            "buckets_epochs_s": tb.tolist(), "rows_epochs_s": tr.tolist()}


def ab_args(doc: str, epochs: int = 8):
    """The command line the in-process A/B scripts share (this one, bench/data_parallel.py)."""
    p = argparse.ArgumentParser(description=doc,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scene", default="hotel")
    p.add_argument("--variants", default="base,st_graph")
    p.add_argument("--epochs", type=int, default=epochs)
    p.add_argument("--json", default=None, metavar="PATH")
    return p.parse_args()


def ab_header(a, **extra) -> dict:
    """The JSON's head (machine, CPU, jax, scene, epochs), printed as one line."""
    out = {"machine": f"{platform.machine()}, {jax.devices()[0].platform}, "
                      f"{available_cores()} core(s)", "cpu": cpu_label(), "jax": jax.__version__,
           **extra, "scene": a.scene, "epochs": a.epochs, "variants": {}}
    print(f"machine: {out['cpu']}, {out['machine']}, jax {jax.__version__}; scene {a.scene}; "
          f"{a.epochs} alternating epochs each, after compile")
    return out


def variant_configs(a):
    """``(variant, cfg)`` per ``--variants``: the defaults, the Base on the NLL alone."""
    for v in a.variants.split(","):
        cfg = Config(scene=a.scene).replace(model={"variant": v})
        yield v, cfg.replace(train={"alpha": 0.0}) if v == "base" else cfg


def main() -> None:
    a = ab_args(__doc__)
    out = ab_header(a)
    print(f"{'variant':<10}{'buckets s':>11}{'rows s':>9}{'rows/buckets':>14}"
          f"{'real slots':>18}")
    for v, cfg in variant_configs(a):
        r = ab(cfg, a.epochs)
        out["variants"][v] = r
        print(f"{v:<10}{r['buckets_s']:>11.3f}{r['rows_s']:>9.3f}"
              f"{r['ratio_rows_over_buckets']:>14.3f}"
              f"{100 * r['buckets_real']:>10.0f}% -> {100 * r['rows_real']:.0f}%")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
