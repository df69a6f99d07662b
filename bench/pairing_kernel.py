#!/usr/bin/env python
"""Why the pairing pads a pair's points to 24 (``kagt_jax.model.pairing.POINT_WIDTHS``): the
hits kernel (``pairing._hits``: ``[P, K, 2, S]`` against ``[P, K, 2, S]``, any over the S
points, bits packed by shifts) timed at several point counts S on random points, per point.

    python bench/pairing_kernel.py [--pairs 2032] [--widths 8,12,16,20,23,24,28,32,48]
                                   [--calls 60] [--json PATH]

2032 pairs of 20 samples: the pairs a 100-pedestrian crossing crowd computes. The widths are
timed in turn, median ms of ``--calls`` warm calls. Set ``XLA_FLAGS=--xla_cpu_max_isa=AVX2``
to see an AVX2 machine's code. Machine: the CPU named in the output.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.model.pairing import ASSIGN_RADIUS_M, _hits
from kagt_jax.provenance import cpu_label

K = 20


def kernel(a, b):
    """``_hits`` itself on ``a, b [P, K, 2, S]``: pair p is row p of ``a`` against row p of
    ``b`` (``[P, K, 1]`` uint32 words)."""
    n = a.shape[0]
    return _hits((a, b), jnp.arange(n), jnp.arange(n), ASSIGN_RADIUS_M)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--pairs", type=int, default=2032)
    p.add_argument("--widths", default="8,12,16,20,23,24,28,32,48")
    p.add_argument("--calls", type=int, default=60)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    rng = np.random.default_rng(0)
    fn = jax.jit(kernel)
    args = {}
    for s in (int(x) for x in a.widths.split(",")):
        args[s] = [jnp.asarray(rng.normal(size=(a.pairs, K, 2, s)), jnp.float32)
                   for _ in range(2)]
        jax.block_until_ready(fn(*args[s]))  # compiles
    t = {s: [] for s in args}
    for _ in range(a.calls):
        for s, ab in args.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*ab))
            t[s].append(1e3 * (time.perf_counter() - t0))
    rows = [{"points": s, "ms": float(np.median(v)), "us_per_point": 1e3 * np.median(v) / s}
            for s, v in t.items()]
    print(f"{cpu_label()}; {a.pairs} pairs x {K} x {K} samples, median of {a.calls} calls")
    print(f"{'points':>6s} {'ms':>7s} {'us/point':>9s}")
    for r in rows:
        print(f"{r['points']:6d} {r['ms']:7.2f} {r['us_per_point']:9.0f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"cpu": cpu_label(), "pairs": a.pairs, "calls": a.calls, "rows": rows},
                      f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
