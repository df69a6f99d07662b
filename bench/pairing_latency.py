#!/usr/bin/env python
"""What pairing costs a robot: ``kagt_plus``'s ``Predictor.predict`` latency (warm, one
window, 20 samples) for N pedestrians with the pairing as served (``pair=True``: every other
pedestrian counted), with the nearest M only (``pair=M``, ``SetConfig.assign_near``) and
without it (``pair=False``), and the Col-I of the joint samples of each (unpaired Col-I:
collisions between sample k of every pedestrian; synthetic crossing crowds).

    python bench/pairing_latency.py [--sizes 8,50,100] [--near 8] [--calls 30] [--json PATH]

Each (N, variant) is called once to compile, then the variants ``--calls`` times in turn; the
table gives the median milliseconds, and "pairing" the median over the rounds of the paired
call's time less the unpaired one's (what the pairing costs). Machine: the CPU named in the
output.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from kagt_jax import Predictor
from kagt_jax.evaluation.probes import crossing_crowd as crowd
from kagt_jax.provenance import cpu_label


def col1(samples: np.ndarray, r: float = 0.2) -> float:
    """Share of pedestrians whose sample k comes within ``r`` of another's sample k, at a
    step, averaged over k (``samples [K, N, T, 2]``)."""
    d = np.linalg.norm(samples[:, :, None] - samples[:, None], axis=-1)  # [K, N, N, T]
    n = samples.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return float((d.min(-1) <= r).any(-1).mean())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--sizes", default="8,50,100")
    p.add_argument("--near", type=int, default=8)
    p.add_argument("--calls", type=int, default=30)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    pred = Predictor.from_spec("kagt_plus:zara1")
    variants = {"paired (served)": True, f"nearest {a.near}": a.near, "unpaired": False}
    rows = []
    print(f"{cpu_label()}; kagt_plus:zara1, 20 samples, median of {a.calls} warm calls")
    print(f"{'N':>4s} " + " ".join(f"{v:>18s}" for v in variants) + "  pairing   (ms; Col-I)")
    for n in (int(x) for x in a.sizes.split(",")):
        obs = crowd(n)
        outs = [pred.predict(obs, 20, pair=pair) for pair in variants.values()]  # compiles
        t = [[] for _ in variants]
        for _ in range(a.calls):  # the variants in turn, so that the box's load hits all alike
            for v, pair in enumerate(variants.values()):
                t0 = time.perf_counter()
                pred.predict(obs, 20, pair=pair)
                t[v].append(1e3 * (time.perf_counter() - t0))
        cells = [{"ms": float(np.median(tv)), "col1": col1(o.samples)}
                 for tv, o in zip(t, outs, strict=True)]
        # the pairing's own cost: each round's paired call less its unpaired one
        extra = float(np.median(np.asarray(t[0]) - np.asarray(t[-1])))
        rows.append({"n": n, **{v: c for v, c in zip(variants, cells, strict=True)},
                     "pairing ms": extra})
        print(f"{n:4d} " + " ".join(f"{c['ms']:9.1f}; {c['col1']:.3f}  " for c in cells)
              + f"{extra:9.1f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"cpu": cpu_label(), "calls": a.calls, "near": a.near, "rows": rows}, f,
                      indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
