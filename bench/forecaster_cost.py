#!/usr/bin/env python
"""What each forecaster costs (issue 49, item 6): parameters, ``Predictor.predict`` latency
for one window of 8 and of 50 pedestrians (warm, 20 samples) and where kagt_plus's time
goes, beside the released Social-STGCNN and KAGT; and the learned set's fit time per scene.

    python bench/forecaster_cost.py [--scene zara1] [--sizes 8,50] [--calls 50]
                                    [--fit-scenes hotel] [--json PATH]

Latency: the median of ``--calls`` warm calls (one call first, which compiles), on
synthetic walkers crossing a 12 m square (``kagt_jax.evaluation.probes.crossing_crowd``).
kagt_plus is timed as served (its samples paired across pedestrians), unpaired
(``pair=False``) and its KAGT backbone alone (``kagt``, the same weights): backbone, set =
unpaired - kagt, pairing = paired - unpaired. Fit: ``fit_sample_set`` on the committed
seed-0 KAGT rb run of each of ``--fit-scenes`` with today's ``SetConfig()`` (features
extracted, 20 epochs); the KAGT backbone's own training time is ``bench/train_speed.py``'s
epoch time times 250 epochs.
Machine: the CPU named in the output.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from kagt_jax import Predictor
from kagt_jax.evaluation.probes import crossing_crowd as crowd
from kagt_jax.provenance import cpu_label, loaded_commit


def n_params(tree) -> int:
    return int(sum(np.size(x) for x in jax.tree_util.tree_leaves(tree)))


def latency(pred, obs, calls: int, **kw) -> float:
    pred.predict(obs, 20, **kw)  # compiles
    t = []
    for _ in range(calls):
        t0 = time.perf_counter()
        pred.predict(obs, 20, **kw)
        t.append(1e3 * (time.perf_counter() - t0))
    return float(np.median(t))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scene", default="zara1")
    p.add_argument("--sizes", default="8,50")
    p.add_argument("--calls", type=int, default=50)
    p.add_argument("--fit-scenes", default="hotel", help="comma list; '' skips the fit")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    preds = {name: Predictor.from_spec(f"{name}:{a.scene}")
             for name in ("social-stgcnn", "kagt", "kagt_plus")}
    params = {name: n_params(pr.variables["params"]) for name, pr in preds.items()}
    head = preds["kagt_plus"].sample_set[0]["params"]
    params["kagt_plus"] += n_params(head)
    print(f"{cpu_label()}; {a.scene}'s models, 20 samples, median of {a.calls} warm calls (ms)")
    print("parameters: " + ", ".join(f"{k} {v:,}" for k, v in params.items())
          + f" (kagt_plus: the KAGT backbone + a head of {n_params(head):,})")
    rows = []
    for n in (int(x) for x in a.sizes.split(",")):
        obs = crowd(n)
        r = {"n": n, "social-stgcnn": latency(preds["social-stgcnn"], obs, a.calls),
             "kagt": latency(preds["kagt"], obs, a.calls),
             "kagt_plus": latency(preds["kagt_plus"], obs, a.calls),
             "kagt_plus unpaired": latency(preds["kagt_plus"], obs, a.calls, pair=False)}
        r["backbone"] = r["kagt"]
        r["set"] = r["kagt_plus unpaired"] - r["kagt"]
        r["pairing"] = r["kagt_plus"] - r["kagt_plus unpaired"]
        rows.append(r)
        print(f"N = {n:3d}: social-stgcnn {r['social-stgcnn']:.1f}, kagt {r['kagt']:.1f}, "
              f"kagt_plus {r['kagt_plus']:.1f} (unpaired {r['kagt_plus unpaired']:.1f}: "
              f"backbone {r['backbone']:.1f} + set {r['set']:.1f} + pairing {r['pairing']:.1f})")
    fits = {}
    for scene in [s for s in a.fit_scenes.split(",") if s]:
        from kagt_jax.model.sample_set import SetConfig
        from kagt_jax.training.sample_set import fit_sample_set
        from kagt_repro.forecaster import folder_of

        t0 = time.perf_counter()
        fit_sample_set(folder_of("rb", scene, 0), SetConfig(), log=None)
        fits[scene] = time.perf_counter() - t0
        print(f"set fit on {scene} s0 (features + 20 epochs): {fits[scene]:.0f} s")
    if a.json:
        Path(a.json).write_text(json.dumps(
            {"cpu": cpu_label(), "commit": loaded_commit(), "scene": a.scene, "calls": a.calls,
             "params": params, "head_params": n_params(head), "rows": rows, "fit_s": fits},
            indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
