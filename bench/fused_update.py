#!/usr/bin/env python
"""One jitted call per update against one per micro-batch, packed rows (issue 34, item 2).

    python bench/fused_update.py [--scene hotel] [--variants base,st_graph] [--epochs 2]

The trainer (``kagt_jax.training.steps.StepPrograms``) dispatches each packed micro-batch
as its own call and then the SGD step. The alternative timed here stacks an update's
micro-batches by shape and runs them in a ``fori_loop`` inside one jitted call with the SGD
step (``fused_update`` below): one dispatch per update instead of about eight. Both give
the same update (checked here on the first update, to float32 rounding); the table prints
the median training time per epoch of each (compilation excluded) and their ratio.
"""

from __future__ import annotations

import argparse
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import Config
from kagt_jax.data.packing import PackedChunk
from kagt_jax.runtime import available_cores
from kagt_jax.training.loop import epoch_plan, init_state, run_epoch, seed_keys, setup
from kagt_jax.training.packed import make_packed_chunk
from kagt_jax.training.steps import make_micro


def fused_update(cfg: Config, mmd: bool):
    """``run(state, data, groups, counts, keep, n_real, alpha, loss_root)``: every chunk of
    an update (``groups``: per shape a ``PackedChunk`` of arrays stacked to a capacity,
    ``counts``: how many are real) accumulated in a ``fori_loop``, then the SGD step."""
    chunk = make_packed_chunk(cfg, mmd)
    _, update, zeros = make_micro(cfg, mmd)

    def run(state, data, groups, counts, keep, n_real, alpha, loss_root):
        acc = zeros(state)
        off = jnp.int32(0)
        for gi, grp in enumerate(groups):

            def body(i, acc, grp=grp, off=off):
                c = jax.tree_util.tree_map(lambda a: a[i], grp)
                return chunk(acc, state, data, c, alpha, loss_root, off + i)

            acc = jax.lax.fori_loop(0, counts[gi], body, acc)
            off = off + counts[gi]
        return update(state, acc, keep, n_real)

    return jax.jit(run, donate_argnums=0)


def stack_groups(chunks, capacity: dict):
    """Per shape of ``capacity`` (``{(R, S, K): C}``, sorted, the plan's own order) the chunks
    of that shape stacked and padded with empty chunks to ``C``; and the real counts."""
    groups, counts = [], []
    for shape in sorted(capacity):
        r, s, k = shape
        mine = [c for c in chunks if c.shape == shape]
        empty = PackedChunk(np.full(k, -1, np.int32), np.full((r, s), -1, np.int32),
                            np.zeros((r, s), np.int32), np.zeros(k, np.float32))
        rows = mine + [empty] * (capacity[shape] - len(mine))
        groups.append(PackedChunk(*(np.stack(a) for a in zip(*rows, strict=True))))
        counts.append(len(mine))
    return tuple(groups), np.asarray(counts, np.int32)


def fused_epoch(run, s, state, epoch, alpha, root, capacity):
    losses = []
    for step in epoch_plan(s.train, s.cfg, epoch):
        groups, counts = stack_groups(step.chunks, capacity)
        state, m = run(state, s.dtrain, groups, counts, np.float32(step.keep),
                       np.float32(step.n_real), alpha, root)
        losses.append(m.loss)
    return state, jnp.stack(losses)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="hotel")
    p.add_argument("--variants", default="base,st_graph")
    p.add_argument("--epochs", type=int, default=2)
    a = p.parse_args()
    print(f"machine: {platform.machine()}, {available_cores()} core(s), jax {jax.__version__}; "
          f"scene {a.scene}; packed rows; median of {a.epochs} epochs after compile")
    print(f"{'variant':<10}{'calls/update s/ep':>19}{'one call s/ep':>15}{'ratio':>7}"
          f"{'first update max rel diff':>27}")
    for v in a.variants.split(","):
        cfg = Config(scene=a.scene).replace(model={"variant": v}, train={"packing": "rows"})
        if v == "base":
            cfg = cfg.replace(train={"alpha": 0.0})
        s = setup(cfg)
        alpha = jnp.float32(cfg.train.alpha)
        _, root = seed_keys(0)
        run = fused_update(cfg, cfg.train.alpha != 0)
        plans = [epoch_plan(s.train, cfg, e) for e in range(a.epochs + 1)]
        capacity: dict = {}
        for plan in plans:
            for step in plan:
                for c in step.chunks:
                    capacity[c.shape] = capacity.get(c.shape, 0)
                for shape in {c.shape for c in step.chunks}:
                    n = sum(c.shape == shape for c in step.chunks)
                    capacity[shape] = max(capacity[shape], n)
        st0 = init_state(cfg, s.steps)
        want, _ = s.programs.iid_step(st0, s.dtrain, plans[0][0], alpha, root)
        got, _ = run(init_state(cfg, s.steps), s.dtrain,
                     *stack_groups(plans[0][0].chunks, capacity),
                     np.float32(plans[0][0].keep), np.float32(plans[0][0].n_real), alpha, root)
        rel = max(float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(y)) + 1e-12))
                  for x, y in zip(jax.tree_util.tree_leaves(got.params),
                                  jax.tree_util.tree_leaves(want.params), strict=True))
        times = {"calls": [], "one": []}
        for mode in ("calls", "one"):
            state = init_state(cfg, s.steps)
            for e in range(a.epochs + 1):
                t0 = time.perf_counter()
                if mode == "calls":
                    state, m = run_epoch(s.programs, state, s.train, s.dtrain, cfg, e, alpha,
                                         root)
                    np.asarray(m.loss)
                else:
                    state, m = fused_epoch(run, s, state, e, alpha, root, capacity)
                    np.asarray(m)
                if e:  # epoch 0 compiles
                    times[mode].append(time.perf_counter() - t0)
        tc, to = np.median(times["calls"]), np.median(times["one"])
        print(f"{v:<10}{tc:>19.3f}{to:>15.3f}{to / tc:>7.2f}{rel:>27.1e}", flush=True)


if __name__ == "__main__":
    main()
