#!/usr/bin/env python
"""Wall time of evaluating the released Social-STGCNN weights on all five test scenes.

    python bench/eval_speed.py [--samples 20] [--runs 3] [--json PATH] [--no-process]

Both with ``bin/eval.py``'s default metrics (``metrics.default_metrics``). In-process: data
loading (from the cache) and compilation are excluded: a first pass warms
up, then the evaluation (forward pass, sampling, best-of-K metrics, host transfer) is timed
``--runs`` times. Whole process: ``bin/eval.py --weights social-stgcnn --scene all`` as a
user runs it, first with an empty compilation cache (cold), then again (warm: the programs
come from the persistent cache, ``kagt_jax.runtime``). The reference's test script takes
~95 s for the same job on the 2-core dev machine (EVAL.md).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax  # noqa: E402

from kagt_jax.config import SCENES, ModelConfig  # noqa: E402
from kagt_jax.data import load_split  # noqa: E402
from kagt_jax.evaluation.evaluate import evaluate_split, scene_summary  # noqa: E402
from kagt_jax.evaluation.metrics import default_metrics  # noqa: E402
from kagt_jax.model.weights import load_social_stgcnn  # noqa: E402
from kagt_jax.provenance import cpu_label  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--json", default=None, metavar="PATH", help="also write the numbers here")
    p.add_argument("--no-process", action="store_true", help="skip the whole-process timings")
    a = p.parse_args()
    cfg = ModelConfig(variant="base", reshape="reference")
    splits = {s: load_split(s, "test") for s in SCENES}
    weights = {s: load_social_stgcnn(s) for s in SCENES}

    def run(seed):
        out = {}
        for s in SCENES:
            key = jax.random.fold_in(jax.random.PRNGKey(seed), SCENES.index(s))
            t = time.perf_counter()
            r = scene_summary(evaluate_split((cfg, weights[s]), splits[s], a.samples, key,
                                             metrics=default_metrics()))
            out[s] = (time.perf_counter() - t, r["ade"], r["fde"])
        return out

    t = time.perf_counter()
    run(0)
    first = time.perf_counter() - t
    times = []
    for i in range(a.runs):
        times.append(run(i + 1))
    print(f"machine: {platform.processor() or platform.machine()}, "
          f"{jax.devices()[0].platform} x{len(jax.devices())}, jax {jax.__version__}")
    print(f"first pass (includes compile): {first:.2f} s")
    print(f"{'scene':<8}{'windows':>9}{'peds':>8}{'time (s), best of runs':>26}")
    for s in SCENES:
        best = min(r[s][0] for r in times)
        print(f"{s:<8}{splits[s].num_windows:>9}{splits[s].num_peds:>8}{best:>26.3f}")
    # The Base graph alone: the reference builds it in Python per window (5-215 ms each).
    import jax.numpy as jnp

    from kagt_jax.data import eval_plan, make_batch
    from kagt_jax.model.graph import base_adjacency

    adj = jax.jit(base_adjacency)
    for n_pad, bsz in ((8, 128), (64, 64)):
        sp = splits["univ"]
        idx = [i for i, n in eval_plan(sp, (n_pad,) if n_pad == 64 else (8, 64), 10**9)
               if n == n_pad][0][:bsz]
        b = make_batch(sp, idx, n_pad)
        rel, mask = jnp.asarray(b.rel[:, :8]), jnp.asarray(b.mask)
        adj(rel, mask).block_until_ready()
        t = time.perf_counter()
        for _ in range(50):
            out = adj(rel, mask)
        out.block_until_ready()
        dt = (time.perf_counter() - t) / 50
        print(f"base graph, batch of {bsz} windows padded to N={n_pad}: {dt * 1e6:.0f} us "
              f"per batch ({dt / bsz * 1e6:.1f} us per window)")
    totals = [sum(r[s][0] for s in SCENES) for r in times]
    print(f"{'total':<25}{min(totals):>26.3f}   (median {sorted(totals)[len(totals)//2]:.3f}; "
          f"reference 95 s; goal <= 5 s)")
    out = {"machine": f"{platform.machine()}, {jax.devices()[0].platform} x{len(jax.devices())}",
           "cpu": cpu_label(), "jax": jax.__version__, "samples": a.samples,
           "metrics": "bin/eval.py's default metrics", "in_process_s": min(totals),
           "first_pass_s": first}
    if not a.no_process:
        out.update(whole_process(a.samples))
        print(f"whole process, bin/eval.py --scene all: cold cache {out['cold_s']:.1f} s "
              f"(goal <= 20 s), warm {out['warm_s']:.1f} s (goal <= 6 s)")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


def whole_process(samples: int) -> dict:
    """Wall time of two ``bin/eval.py --scene all`` processes sharing a fresh cache folder."""
    repo = Path(__file__).resolve().parent.parent
    cmd = [sys.executable, str(repo / "bin" / "eval.py"), "--weights", "social-stgcnn",
           "--scene", "all", "--samples", str(samples)]
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, KAGT_COMPILE_CACHE=d)
        walls = []
        for _ in range(2):
            t = time.perf_counter()
            r = subprocess.run(cmd, env=env, capture_output=True, text=True)
            walls.append(time.perf_counter() - t)
            if r.returncode != 0:
                raise RuntimeError(f"bin/eval.py failed: {r.stderr[-500:]}")
    return {"cold_s": walls[0], "warm_s": walls[1]}


if __name__ == "__main__":
    main()
