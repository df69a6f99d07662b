#!/usr/bin/env python
"""Latency of one warm ``Predictor.predict`` call: N pedestrians of one scene moment, K samples.

    python bench/predict_speed.py [--samples 20] [--calls 300] [--model base|st_graph]
                                  [--json PATH]

Per N (1, 2, 4, 8, 12, 16, 32): one call's wall time, median and 95th percentile over
``--calls`` calls after a warm-up, including the host-to-device copy of the observed
positions and the copy of every output back to numpy (what a caller pays). ``base`` is the
released Social-STGCNN (zara1); ``st_graph`` is KAGT with freshly initialised weights (its
cost does not depend on their values). Goal (issue 9): <= 5 ms for N <= 16, K = 20, on the
2-core dev machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax  # noqa: E402
import numpy as np  # noqa: E402

from kagt_jax.config import ModelConfig  # noqa: E402
from kagt_jax.evaluation.predict import Predictor  # noqa: E402
from kagt_jax.model.network import TrajectoryModel, init_variables  # noqa: E402

GOAL_MS = 5.0


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--calls", type=int, default=300)
    p.add_argument("--model", choices=["base", "st_graph"], default="base")
    p.add_argument("--json", default=None, metavar="PATH")
    a = p.parse_args()
    if a.model == "base":
        pred = Predictor.from_released("zara1")
    else:
        cfg = ModelConfig(variant="st_graph")
        pred = Predictor(cfg, init_variables(TrajectoryModel(cfg), jax.random.PRNGKey(0)),
                         name="st_graph (random init)")
    rng = np.random.default_rng(0)
    key = jax.random.PRNGKey(0)
    print(f"machine: {platform.machine()}, jax {jax.__version__}, {jax.devices()[0].platform}; "
          f"model {pred.name}, K = {a.samples}")
    print(f"{'N':>4}  {'median ms':>10}  {'p95 ms':>8}")
    rows = {}
    for n in (1, 2, 4, 8, 12, 16, 32):
        obs = (rng.normal(size=(n, 8, 2)) * 0.3).cumsum(1).astype(np.float32)
        for _ in range(5):
            pred.predict(obs, a.samples, key)
        t = []
        for _ in range(a.calls):
            t0 = time.perf_counter()
            pred.predict(obs, a.samples, key)
            t.append(time.perf_counter() - t0)
        med, p95 = np.median(t) * 1e3, np.percentile(t, 95) * 1e3
        rows[n] = {"median_ms": float(med), "p95_ms": float(p95)}
        print(f"{n:>4}  {med:>10.3f}  {p95:>8.3f}")
    worst = max(v["median_ms"] for n, v in rows.items() if n <= 16)
    print(f"worst median for N <= 16: {worst:.3f} ms (goal <= {GOAL_MS:g} ms: "
          f"{'met' if worst <= GOAL_MS else 'MISSED'})")
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": platform.machine(),
                                            "jax": jax.__version__, "model": pred.name,
                                            "samples": a.samples, "per_n": rows,
                                            "worst_median_ms_n_le_16": worst}, indent=2))


if __name__ == "__main__":
    main()
