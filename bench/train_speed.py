#!/usr/bin/env python
"""Training throughput on one scene: windows/s, epoch-with-validation time and FLOP/s.

    python bench/train_speed.py [--scene hotel] [--variants base,st_graph] [--epochs 3]
                                [--sweep 4x3] [--sweep-mode processes|vmap]
                                [--sweep-conv auto|conv|matmul] [--batching iid]
                                [--alpha A] [--packing buckets|rows] [--devices auto|K]
                                [--json PATH]

Compilation is excluded (a first epoch warms every shape up). FLOPs come from XLA's cost
analysis of each compiled step, summed over the steps of an epoch (``n/a`` for ``iid``
batching, the default, whose steps are several programs). ``--sweep AxS`` also times
an A-alpha x S-seed sweep against one member trained alone: ``processes`` (the default on
the CPU, ``bin/sweep.py``: per-epoch wall = the members' median epochs summed over the
workers) or ``vmap`` (one program, this process); the member trained alone for
that comparison runs on one device, as a sweep's members do. The solo rows train on
``--devices`` (default ``auto``, what ``bin/train.py`` does: two CPU devices on two cores;
``1`` for the one-device Python API default). The
reference trains ~540 windows/s and takes ~9.25 s per hotel epoch with validation on the
2-core dev machine (READING section 2).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from kagt_jax.commands.train import devices_arg  # noqa: E402
from kagt_jax.runtime import configure  # noqa: E402

# --devices is read before JAX starts: it sets the CPU device count.
_pre = argparse.ArgumentParser(add_help=False)
_pre.add_argument("--devices", type=devices_arg, default="auto")
DEVICES = _pre.parse_known_args(sys.argv[1:])[0].devices
configure(devices=DEVICES if DEVICES == "auto" or DEVICES > 1 else None, cache=False)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from kagt_jax.config import Config, pack_widths  # noqa: E402
from kagt_jax.data import train_plan  # noqa: E402
from kagt_jax.provenance import cpu_label, loaded_commit  # noqa: E402
from kagt_jax.runtime import available_cores  # noqa: E402
from kagt_jax.training.loop import init_state, run_epoch, seed_keys, setup, validate  # noqa: E402
from kagt_jax.training.steps import member_conv  # noqa: E402
from kagt_jax.training.sweep import stack_members  # noqa: E402


def flops_of_epoch(comp, state, dtrain, plan, alpha, root):
    per = {}
    for _, n_pad in plan:
        if n_pad not in per:
            idx = jnp.zeros((len(plan[0][0]),), jnp.int32)
            c = comp._step.lower(state, dtrain, idx, alpha, root, n_pad).compile()
            ca = c.cost_analysis()
            ca = ca[0] if isinstance(ca, list | tuple) else ca
            per[n_pad] = float(ca.get("flops", 0.0))
    return sum(per[n] for _, n in plan)


def time_training(cfg, members=None, epochs=3, devices=None, conv="conv"):
    """Returns (train s/epoch, val s/epoch, windows, flops/epoch, CPU s/epoch, devices): the
    CPU time is the process's over the timed epochs (all threads: cores used = CPU s / wall
    s); ``devices`` as ``train(devices=...)`` (a sweep: one); ``conv``: the members'
    TXP-CNN form (``steps.member_conv``)."""
    su = setup(cfg, members=bool(members), devices=None if members else devices,
               conv=conv if members else "conv")
    train_s, val_s, spe, comp = su.train, su.val, su.steps, su.programs
    dtrain, dval = su.dtrain_all, su.dval
    if members:
        mem = stack_members(cfg, members, spe, conv)
        state, alpha, root = mem.state, mem.alpha, mem.loss_root
    else:
        state = init_state(cfg, spe)
        alpha = jnp.asarray(cfg.train.alpha, jnp.float32)
        root = seed_keys(cfg.train.seed)[1]

    def variables(st):
        return st.variables

    state, losses = run_epoch(comp, state, train_s, dtrain, cfg, 0, alpha, root)  # compile
    jax.block_until_ready(validate(comp, variables(state), val_s, dval, cfg))
    tt, tv = [], []
    c0 = time.process_time()
    for e in range(1, epochs + 1):
        t0 = time.perf_counter()
        state, losses = run_epoch(comp, state, train_s, dtrain, cfg, e, alpha, root)
        np.asarray(losses)
        t1 = time.perf_counter()
        np.asarray(validate(comp, variables(state), val_s, dval, cfg))
        tt.append(t1 - t0)
        tv.append(time.perf_counter() - t1)
    cpu = (time.process_time() - c0) / epochs  # every thread's CPU time, per epoch
    if cfg.train.batching == "iid":  # several programs per step: no single cost analysis
        fl = float("nan")
    else:
        plan = train_plan(train_s, cfg.train.batch_size, cfg.data.buckets,
                          cfg.train.data_seed, 0, cfg.train.batching)
        fl = flops_of_epoch(comp, state, su.dtrain, plan, alpha, root)
    return (float(np.median(tt)), float(np.median(tv)), train_s.num_windows, fl, cpu,
            len(su.devices))


def sweep_processes(cfg, members, epochs, workers, root):
    """Per-epoch wall of a process sweep: each member's median epoch (with validation, as
    logged by its worker, start-up and compilation excluded) summed, over the workers."""
    import shutil

    from kagt_jax.training.queue import RunSpec, run_queue

    shutil.rmtree(root, ignore_errors=True)
    c = cfg.replace(train={"epochs": epochs + 1})
    specs = [RunSpec(c.replace(train={"alpha": al, "seed": sd})) for al, sd in members]
    t0 = time.perf_counter()
    st = run_queue(specs, root, None, workers, log=lambda m: None, table_every_s=None)
    wall = time.perf_counter() - t0
    if any(v != "done" for v in st.values()):
        raise RuntimeError(f"sweep members failed: {st}")
    per = []
    for sp in specs:
        rows = [json.loads(x) for x in (Path(root) / sp.name / "metrics.jsonl").read_text()
                .splitlines()]
        per.append(float(np.median([r["epoch_s"] for r in rows[1:]])))  # epoch 0 compiles
    return sum(per) / workers, per, wall


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="hotel")
    p.add_argument("--variants", default="base,st_graph")
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--batching", default=None, help="default: the config's (iid)")
    p.add_argument("--sweep", default="4x3", help="AxS members, or 'none'")
    p.add_argument("--sweep-mode", default="processes", choices=["processes", "vmap"])
    p.add_argument("--sweep-conv", default="auto", choices=["auto", "conv", "matmul"],
                   help="the vmapped members' TXP-CNN form (auto: matmul on the CPU)")
    p.add_argument("--workers", type=int, default=None, help="process sweep (default: cores)")
    p.add_argument("--alpha", type=float, default=None,
                   help="the KAGT variants' MMD weight (default: the config's, 0.3; 0 leaves "
                        "the MMD out of the step)")
    p.add_argument("--packing", default=None, choices=["buckets", "rows"],
                   help="train.packing of iid micro-batches (default: the config's)")
    p.add_argument("--pack-widths", default=None, help="train.pack_widths, e.g. 32,64")
    p.add_argument("--micro-nodes", type=int, default=None, help="train.micro_nodes")
    p.add_argument("--devices", type=devices_arg, default="auto",
                   help="the solo rows' training devices: auto (bin/train.py's default) or K")
    p.add_argument("--json", default=None, metavar="PATH", help="also write the numbers here")
    a = p.parse_args()
    base = Config(scene=a.scene)
    if a.packing:
        base = base.replace(train={"packing": a.packing})
    if a.pack_widths:
        base = base.replace(train={"pack_widths": tuple(int(x) for x in a.pack_widths.split(","))})
    if a.micro_nodes:
        base = base.replace(train={"micro_nodes": a.micro_nodes})
    batching = a.batching or base.train.batching
    out = {"machine": f"{platform.machine()}, {jax.devices()[0].platform} "
                      f"x{len(jax.devices())}, {available_cores()} core(s)",
           "jax": jax.__version__, "scene": a.scene, "batching": batching,
           "cpu": cpu_label(), "commit": loaded_commit() or "unknown",
           "packing": base.train.packing,
           "micro_nodes": base.train.micro_nodes,
           "epochs_timed": a.epochs, "solo": {}}
    print(f"machine: {out['machine']}, jax {jax.__version__}; scene {a.scene}; batching "
          f"{batching}, packing {base.train.packing}, micro_nodes "
          f"{base.train.micro_nodes}; median of {a.epochs} epochs after compile")
    head = (f"{'variant':<10}{'devices':>8}{'windows/s':>11}{'train s/ep':>12}{'val s/ep':>10}"
            f"{'epoch+val s':>13}{'CPU s/ep':>10}{'GFLOP/ep':>10}{'GFLOP/s':>9}"
            f"{'vs ref 9.25s':>14}")
    print(head)
    print("-" * len(head))
    for v in a.variants.split(","):
        cfg = base.replace(model={"variant": v}, train={"batching": batching})
        if v == "base":
            cfg = cfg.replace(train={"alpha": 0.0})  # the Base trains on the NLL alone
        elif a.alpha is not None:
            cfg = cfg.replace(train={"alpha": a.alpha})
        tt, tv, w, fl, cpu, nd = time_training(cfg, epochs=a.epochs, devices=DEVICES)
        out["solo"][v] = {"epoch_val_s": tt + tv, "train_s": tt, "val_s": tv, "cpu_s": cpu,
                          "windows_per_s": w / tt, "pack_widths": list(pack_widths(cfg)),
                          "devices": nd}
        gf = "n/a" if np.isnan(fl) else f"{fl / 1e9:.2f}"  # iid: no single program per step
        gfs = "n/a" if np.isnan(fl) else f"{fl / 1e9 / tt:.2f}"
        print(f"{v:<10}{nd:>8}{w / tt:>11.0f}{tt:>12.3f}{tv:>10.3f}{tt + tv:>13.3f}"
              f"{cpu:>10.2f}{gf:>10}{gfs:>9}{9.25 / (tt + tv):>13.1f}x")
    print("reference: 540 windows/s, 9.25 s per hotel epoch with validation")
    if a.sweep != "none":
        na, ns = (int(x) for x in a.sweep.split("x"))
        alphas = [round(0.1 * (i + 1), 3) for i in range(na)]
        members = [(al, s) for al in alphas for s in range(ns)]
        v = a.variants.split(",")[-1]
        cfg = base.replace(model={"variant": v}, train={"batching": batching})
        t1, v1, w, _, _, _ = time_training(cfg, epochs=a.epochs)  # one device
        solo = t1 + v1
        conv = member_conv(a.sweep_conv)
        if a.sweep_mode == "vmap":
            tm, vm, _, _, _, _ = time_training(cfg, members=members, epochs=a.epochs, conv=conv)
            ep, per = tm + vm, None
        else:
            workers = a.workers or available_cores()
            ep, per, wall = sweep_processes(cfg, members, a.epochs, workers,
                                            "runs/bench-sweep")
        out["sweep"] = {"members": len(members), "variant": v, "mode": a.sweep_mode,
                        "conv": conv if a.sweep_mode == "vmap" else None,
                        "epoch_s": ep, "solo_epoch_s": solo, "ratio": ep / solo,
                        "member_epoch_s": per}
        print(f"sweep {na}x{ns} = {len(members)} members ({v}, {a.sweep_mode}): {ep:.3f} s "
              f"per epoch vs one member solo {solo:.3f} s -> {ep / solo:.2f}x (goal <= 5x)")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
