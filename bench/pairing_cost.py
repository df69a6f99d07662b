#!/usr/bin/env python
"""What pairing the learned set across pedestrians (``SetConfig.assign``, rule 5 of issue 32)
costs at evaluation: ``kagt_plus``'s bundled run of each scene on its test split, unpaired
and paired, with ``bin/eval.py``'s default metrics.

    python bench/pairing_cost.py [--runs 3] [--scenes eth,hotel,univ,zara1,zara2] [--json PATH]

Per scene: a first pass of each compiles (excluded), then ``--runs`` timed passes, the two
variants interleaved so that a machine's load affects both alike; the table gives the best
of the runs and the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from kagt_jax.config import SCENES, run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split, scene_key
from kagt_jax.evaluation.metrics import default_metrics
from kagt_jax.evaluation.sources import pretrained_run, pretrained_sample_set
from kagt_jax.provenance import cpu_label
from kagt_jax.training.rundir import load_run_variables


def _score(src, split, key, scene):
    return evaluate_split(src, split, 20, key, scene=scene, metrics=default_metrics())


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--scenes", default=",".join(SCENES))
    p.add_argument("--json", default=None)
    a = p.parse_args()
    rows = []
    print(f"{'scene':8s} {'peds':>5s} {'unpaired s':>11s} {'paired s':>9s} {'ratio':>6s}")
    for scene in a.scenes.split(","):
        run = pretrained_run("kagt_plus", scene)
        cfg, variables = load_run_variables(run)
        set_vars, set_cfg = pretrained_sample_set("kagt_plus", run)
        split = load_split(scene, "test", run_data_config(cfg))
        srcs = {on: SampleSetSource((cfg.model, variables),
                                    (set_vars, dataclasses.replace(set_cfg, assign=on)))
                for on in (False, True)}
        key = scene_key(0, scene)
        for on in (False, True):
            n = len(_score(srcs[on], split, key, scene)["ade"])  # compile
        best = {False: float("inf"), True: float("inf")}
        for _ in range(a.runs):
            for on in (False, True):
                t0 = time.perf_counter()
                _score(srcs[on], split, key, scene)
                best[on] = min(best[on], time.perf_counter() - t0)
        rows.append({"scene": scene, "peds": n, "unpaired_s": best[False],
                     "paired_s": best[True], "ratio": best[True] / best[False]})
        r = rows[-1]
        print(f"{scene:8s} {n:5d} {r['unpaired_s']:11.2f} {r['paired_s']:9.2f} "
              f"{r['ratio']:6.2f}", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"machine": cpu_label(), "runs": a.runs, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
