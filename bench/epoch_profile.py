#!/usr/bin/env python
"""Where one training epoch's time goes, part by part, in the trainer's own programs.

    python bench/epoch_profile.py [--scene hotel] [--variants base,st_graph] [--alpha 0.3]
                                  [--reps 3] [--json PATH]
    python bench/epoch_profile.py --plan-only [--buckets 4,6,8,12,16] [--micro-nodes 128]
                                  [--packing rows|buckets]

For each variant, one ``iid`` epoch plan (epoch 1) is run three ways with the compiled
programs ``kagt_jax.training.loop.StepPrograms`` trains with, after a warm-up pass that
compiles them:

- ``blocked``: every micro-batch (``chunk``) and every update waits for its result, so each
  part's time is its own: the micro-batches summed per shape (``B x N`` bucketed, ``R x S x K``
  packed: ``kagt_jax.data.packing``), the updates, and the
  validation pass. A KAGT variant is run twice, without and with the MMD term, so the MMD's
  share is the difference (the Base trains without it).
- ``epoch``: ``kagt_jax.training.loop.run_epoch`` as the trainer calls it (asynchronous dispatch),
  plus validation: the figure ``bench/train_speed.py`` reports.

It also prints the plan's padding: the share of padded pedestrian slots that hold a real
pedestrian, an empty filler window, or padding inside a window. The median of ``--reps``
passes is printed. The last row, ``epoch`` minus the blocked parts, is negative when
asynchronous dispatch overlaps the parts (XLA's CPU client uses a second thread) and
positive when Python and host work add time of their own. ``--buckets`` and
``--micro-nodes`` change ``data.buckets`` and ``train.micro_nodes`` (what is timed is then
that configuration); ``--plan-only`` prints the plan's padding without timing anything.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter
from pathlib import Path

import jax  # noqa: E402
import numpy as np  # noqa: E402

from kagt_jax.config import Config, pack_widths  # noqa: E402
from kagt_jax.data.packing import PackedChunk  # noqa: E402
from kagt_jax.provenance import cpu_label  # noqa: E402
from kagt_jax.runtime import available_cores  # noqa: E402
from kagt_jax.training.loop import (  # noqa: E402
    StepPrograms,
    epoch_plan,
    init_state,
    load_data,
    run_epoch,
    seed_keys,
    setup,
    validate,
)


def _shape(ch) -> tuple:
    """A micro-batch's compiled shape: ``(B, N)`` bucketed, ``(R, S, K)`` packed."""
    return ch.shape if isinstance(ch, PackedChunk) else (len(ch[0]), ch[1])


def plan_padding(train, plan) -> dict:
    """Slots of the epoch's micro-batches: real pedestrians, filler windows, padding (a
    packed plan's empty slots all count as padding)."""
    slots = real = filler = 0
    for step in plan:
        for ch in step.chunks:
            if isinstance(ch, PackedChunk):
                slots += ch.slot_w.size
                real += int((ch.slot_w >= 0).sum())
                continue
            idx, n_pad, _ = ch
            idx = np.asarray(idx)
            slots += len(idx) * n_pad
            filler += int((idx < 0).sum()) * n_pad
            real += int(train.n[idx[idx >= 0]].sum())
    return {"micro_batches": sum(len(s.chunks) for s in plan), "slots": slots,
            "real": real / slots, "filler_windows": filler / slots,
            "window_padding": (slots - real - filler) / slots}


def blocked_pass(comp, state, dtrain, plan, alpha, root):
    """Times each micro-batch and update with a wait: ({(B, N): s}, updates s)."""
    per_shape: dict = {}
    t_upd = 0.0
    for step in plan:
        acc = jax.block_until_ready(comp._zeros(state))
        for ci, ch in enumerate(step.chunks):
            t0 = time.perf_counter()
            if isinstance(ch, PackedChunk):
                acc = jax.block_until_ready(comp._pchunk(acc, state, dtrain, ch, alpha, root,
                                                         np.int32(ci)))
            else:
                idx, n_pad, w = ch
                acc = jax.block_until_ready(comp._chunk(
                    acc, state, dtrain, np.asarray(idx, np.int32), np.asarray(w, np.float32),
                    alpha, root, np.int32(ci), n_pad))
            k = _shape(ch)
            per_shape[k] = per_shape.get(k, 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        state, _ = jax.block_until_ready(comp._update(
            state, acc, np.float32(step.keep), np.float32(step.n_real)))
        t_upd += time.perf_counter() - t0
    return per_shape, t_upd, state


def profile(cfg: Config, reps: int) -> dict:
    su = setup(cfg)
    train_s, val_s, spe, dtrain, dval = su.train, su.val, su.steps, su.dtrain, su.dval
    alpha = np.float32(cfg.train.alpha)
    root = seed_keys(cfg.train.seed)[1]
    plan = epoch_plan(train_s, cfg, 1)
    out = {"windows": train_s.num_windows, "updates": len(plan),
           "padding": plan_padding(train_s, plan)}
    with_mmd = cfg.train.alpha != 0
    comps = {"nll": StepPrograms(cfg.replace(train={"alpha": 0.0}))}
    if with_mmd:
        comps["nll+mmd"] = StepPrograms(cfg)
    state0 = init_state(cfg, spe)

    def variables(st):
        return st.variables

    for comp in comps.values():  # compile every shape
        st, _ = run_epoch(comp, jax.tree_util.tree_map(np.array, state0), train_s, dtrain,
                          cfg, 1, alpha, root)
        jax.block_until_ready(validate(comp, variables(st), val_s, dval, cfg))
    counts = Counter(_shape(c) for step in plan for c in step.chunks)
    res: dict = {}
    for name, comp in comps.items():
        shapes, upd, val, ep = [], [], [], []
        for _ in range(reps):
            st = jax.tree_util.tree_map(np.array, state0)
            s, u, st = blocked_pass(comp, st, dtrain, plan, alpha, root)
            shapes.append(s)
            upd.append(u)
            t0 = time.perf_counter()
            jax.block_until_ready(validate(comp, variables(st), val_s, dval, cfg))
            val.append(time.perf_counter() - t0)
            st = jax.tree_util.tree_map(np.array, state0)
            t0 = time.perf_counter()
            st, losses = run_epoch(comp, st, train_s, dtrain, cfg, 1, alpha, root)
            np.asarray(losses)
            np.asarray(validate(comp, variables(st), val_s, dval, cfg))
            ep.append(time.perf_counter() - t0)
        keys = sorted(shapes[0], key=lambda k: k[1])
        res[name] = {
            "chunks_s": {"x".join(map(str, k)): float(np.median([s[k] for s in shapes]))
                         for k in keys},
            "chunk_counts": {"x".join(map(str, k)): counts[k] for k in keys},
            "updates_s": float(np.median(upd)), "val_s": float(np.median(val)),
            "epoch_val_s": float(np.median(ep)),
        }
    out["programs"] = res
    return out


def show(v: str, r: dict) -> None:
    p = r["padding"]
    print(f"\n== {v}: {r['windows']} windows, {r['updates']} updates, {p['micro_batches']} "
          f"micro-batches, {p['slots']} padded slots: {p['real']:.0%} real, "
          f"{p['filler_windows']:.0%} filler windows, {p['window_padding']:.0%} padding "
          "inside windows")
    progs = r["programs"]
    nll = progs["nll"]
    mmd = progs.get("nll+mmd")
    print(f"{'part':<34}{'calls':>7}{'ms/call':>9}{'s/epoch':>9}")
    tot_chunks = 0.0
    for shape, s in nll["chunks_s"].items():
        c = nll["chunk_counts"][shape]
        tot_chunks += s
        print(f"{'  model fwd+bwd, micro-batch ' + shape:<34}{c:>7}{s / c * 1e3:>9.2f}{s:>9.3f}")
    print(f"{'model fwd+bwd, all micro-batches':<34}{'':>7}{'':>9}{tot_chunks:>9.3f}")
    rows = [("SGD updates", r["updates"], nll["updates_s"])]
    top = mmd or nll
    if mmd:
        m = sum(mmd["chunks_s"].values()) - tot_chunks
        rows.append(("MMD term (with - without)", p["micro_batches"], m))
    rows.append(("validation", None, top["val_s"]))
    for name, calls, s in rows:
        per = f"{s / calls * 1e3:>9.2f}" if calls else f"{'':>9}"
        print(f"{name:<34}{(calls or ''):>7}{per}{s:>9.3f}")
    blocked = sum(top["chunks_s"].values()) + top["updates_s"] + top["val_s"]
    print(f"{'sum of the parts (blocked)':<34}{'':>16}{blocked:>9.3f}")
    print(f"{'epoch + val as trained (async)':<34}{'':>16}{top['epoch_val_s']:>9.3f}")
    print(f"{'async - blocked (< 0: overlap)':<34}{'':>16}{top['epoch_val_s'] - blocked:>9.3f}")


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="hotel")
    p.add_argument("--variants", default="base,st_graph")
    p.add_argument("--alpha", type=float, default=None,
                   help="the KAGT variants' MMD weight (default: the config's)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--buckets", default=None, help="data.buckets, e.g. 4,8,16,32,64")
    p.add_argument("--micro-nodes", type=int, default=None, help="train.micro_nodes")
    p.add_argument("--packing", choices=("rows", "buckets"), default=None,
                   help="train.packing (default: the config's, rows)")
    p.add_argument("--plan-only", action="store_true", help="the padding only, no timing")
    p.add_argument("--json", default=None, metavar="PATH")
    a = p.parse_args()
    base = Config(scene=a.scene)
    if a.buckets:
        base = base.replace(data={"buckets": tuple(int(x) for x in a.buckets.split(","))})
    if a.micro_nodes:
        base = base.replace(train={"micro_nodes": a.micro_nodes})
    if a.packing:
        base = base.replace(train={"packing": a.packing})
    if a.plan_only:
        train_s = load_data(base)[0]
        for v in a.variants.split(","):
            cfg = base.replace(model={"variant": v})
            plan = epoch_plan(train_s, cfg, 1)
            p = plan_padding(train_s, plan)
            shapes = {_shape(c) for st in plan for c in st.chunks}
            rows = f" {pack_widths(cfg)}" if cfg.train.packing == "rows" else ""
            print(f"{a.scene} {v}: packing {cfg.train.packing}{rows}, buckets "
                  f"{cfg.data.buckets}, micro_nodes {cfg.train.micro_nodes}: "
                  f"{p['micro_batches']} micro-batches of {len(shapes)} shapes, {p['slots']} "
                  f"padded slots: {p['real']:.0%} real, {p['filler_windows']:.0%} filler "
                  f"windows, {p['window_padding']:.0%} padding inside windows or rows")
        return
    out = {"machine": f"{platform.machine()}, {jax.devices()[0].platform}, "
                      f"{available_cores()} core(s)", "cpu": cpu_label(), "jax": jax.__version__,
           "packing": base.train.packing,
           "scene": a.scene, "variants": {}}
    print(f"machine: {out['machine']}, jax {jax.__version__}; scene {a.scene}; "
          f"median of {a.reps} passes after compile")
    for v in a.variants.split(","):
        cfg = base.replace(model={"variant": v})
        if v == "base":
            cfg = cfg.replace(train={"alpha": 0.0})
        elif a.alpha is not None:
            cfg = cfg.replace(train={"alpha": a.alpha})
        r = profile(cfg, a.reps)
        out["variants"][v] = r
        show(v, r)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
