#!/usr/bin/env python
"""How many samples KDE-NLL needs: two sampling seeds must agree to 0.05 nats (issue 21).

    python scripts/kde_samples.py [--scene hotel] [--counts 100,300,1000,2000]

Evaluates the released Social-STGCNN weights on the scene's test split with KDE-NLL from
each count of samples, under sampling seeds 0 and 1, and prints count -> KDE-NLL per seed ->
|difference| -> seconds. The default ``DEFAULT_KDE_SAMPLES`` is the smallest count whose
difference is under 0.05 (docs/decisions.md, "Field metrics").
"""

from __future__ import annotations

import argparse
import time

from kagt_jax.evaluation.evaluate import evaluate
from kagt_jax.model.weights import released_source


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scene", default="hotel")
    ap.add_argument("--counts", default="100,300,1000,2000")
    a = ap.parse_args(argv)
    name, src = released_source("social-stgcnn")
    print("| samples | KDE-NLL seed 0 | seed 1 | difference | seconds (both seeds) |")
    print("|---|---|---|---|---|")
    for n in (int(x) for x in a.counts.split(",")):
        t0 = time.perf_counter()
        v = [evaluate({name: src}, scenes=[a.scene], seed=s, metrics=(), kde_samples=n)
             ["models"][name]["scenes"][a.scene]["kde_nll"] for s in (0, 1)]
        print(f"| {n} | {v[0]:.4f} | {v[1]:.4f} | {abs(v[0] - v[1]):.4f} | "
              f"{time.perf_counter() - t0:.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
