#!/usr/bin/env python
"""The attention's two routes, group size by group size: where ``SMALL_GROUP`` belongs.

    python bench/attention_routes.py [--groups 448] [--sizes 4,5,6,7,8,12,16] [--repeats 30]

``attention_aggregate`` sends groups of ``M <= SMALL_GROUP`` nodes (no logit bias, no packed
windows) to ``_aggregate_small`` (the heads as one block-diagonal matmul per group) and all
others to ``_aggregate_batched`` (one batched matmul over groups and heads). Which is faster
depends on the CPU's vector width and XLA's kernels, so this prints, per group size ``M``,
the median wall time of each route's jitted forward pass and of forward+backward (4 heads,
``d_k`` 8, 5 channels: the model's), the two routes interleaved so that a drifting machine
reaches both alike. The crossover is where ``SMALL_GROUP`` should sit on that machine
(docs/decisions.md, "The batched attention's backward pass").
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.model.attention import SMALL_GROUP, _aggregate_batched, _aggregate_small
from kagt_jax.provenance import cpu_signature

ROUTES = {"small": _aggregate_small, "batched": _aggregate_batched}


def timed(f, *args) -> float:
    t = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - t


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--groups", type=int, default=448, help="groups G (448: a micro-batch's "
                   "pedestrians for the temporal graph)")
    p.add_argument("--sizes", default="4,5,6,7,8,12,16", help="group sizes M")
    p.add_argument("--repeats", type=int, default=30)
    a = p.parse_args()
    rng = np.random.default_rng(0)
    G, H, d, C = a.groups, 4, 8, 5
    sig = cpu_signature()
    print(f"machine: {sig['cpu']}, XLA ISA {sig['isa']}, "
          f"jax {jax.__version__}; G = {G}, 4 heads; SMALL_GROUP = {SMALL_GROUP}; "
          f"median ms of {a.repeats}")
    print(f"{'M':>4}{'small fwd':>11}{'batched fwd':>13}{'small f+b':>11}{'batched f+b':>13}"
          f"{'faster':>9}")
    for M in (int(x) for x in a.sizes.split(",")):
        q, k = (jnp.asarray(rng.normal(size=(G, M, H, d)), jnp.float32) for _ in range(2))
        v = jnp.asarray(rng.normal(size=(G, M, H, C)), jnp.float32)
        mask = jnp.asarray(rng.random((G, M)) < 0.8, jnp.float32)
        w = jnp.asarray(rng.normal(size=(G, M, H, C)), jnp.float32)
        progs = {}
        for name, f in ROUTES.items():
            fwd = jax.jit(lambda q, k, v, f=f, m=mask: f(q, k, v, m))
            both = jax.jit(jax.grad(lambda q, k, v, f=f, m=mask, w=w: jnp.sum(w * f(q, k, v, m)),
                                    argnums=(0, 1, 2)))
            progs[name] = (fwd, both)
            timed(fwd, q, k, v), timed(both, q, k, v)  # compile
        t = {(n, i): [] for n in ROUTES for i in range(2)}
        for _ in range(a.repeats):
            for n, fs in progs.items():
                for i, f in enumerate(fs):
                    t[n, i].append(timed(f, q, k, v))
        ms = {key: 1e3 * float(np.median(x)) for key, x in t.items()}
        best = "small" if ms["small", 1] < ms["batched", 1] else "batched"
        print(f"{M:>4}{ms['small', 0]:>11.3f}{ms['batched', 0]:>13.3f}{ms['small', 1]:>11.3f}"
              f"{ms['batched', 1]:>13.3f}{best:>9}")


if __name__ == "__main__":
    main()
