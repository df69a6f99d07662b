#!/usr/bin/env python
"""Why the pairing pads a pair's points to 24 (``kagt_jax.model.pairing.POINT_WIDTHS``): the
hits kernel (``_hits``' form: ``[P, K, 2, S]`` against ``[P, K, 2, S]``, any over the S points,
bits packed by shifts) timed at several point counts S on random points, per point.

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

from kagt_jax.model.pairing import PAIR_CHUNK
from kagt_jax.provenance import cpu_label

K = 20


def kernel(a, b):
    """``a, b [P, K, 2, S]`` -> ``[P, K, 1]`` uint32 words (bits over b's samples)."""
    def chunk(ab):
        x, y = ab
        d2 = (jnp.square(x[:, :, None, 0] - y[:, None, :, 0])
              + jnp.square(x[:, :, None, 1] - y[:, None, :, 1]))
        hit = jnp.any(d2 <= 0.04, axis=-1).astype(jnp.uint32)
        hit = jnp.pad(hit, ((0, 0), (0, 0), (0, 32 - K))).reshape(-1, K, 1, 32)
        return jnp.sum(jnp.left_shift(hit, jnp.arange(32, dtype=jnp.uint32)), -1,
                       dtype=jnp.uint32)
    n = a.shape[0] // PAIR_CHUNK
    cut = n * PAIR_CHUNK
    return jax.lax.map(chunk, (a[:cut].reshape(n, PAIR_CHUNK, *a.shape[1:]),
                               b[:cut].reshape(n, PAIR_CHUNK, *b.shape[1:])))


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
