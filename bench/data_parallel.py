#!/usr/bin/env python
"""One training device against two (both cores), epoch by epoch in one process.

    python bench/data_parallel.py [--variants base,st_graph] [--scene hotel] [--epochs 8]
                                  [--json PATH]

Sets ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` itself. Per variant (the
config's defaults; the Base with ``alpha = 0``), both trainers (``train(devices=1)`` and
``train(devices=2)``) are compiled first (an epoch each, its time printed: a shape compiles
once per device), then their epochs alternate, each followed by its validation pass, so this
box's drift reaches both alike (as ``bench/packing_ab.py``). Printed: the median epoch with
validation of each, the median of the per-pair ratios, and the largest parameter difference
and the validation NLLs after the same epochs (float32 rounding compounded over the
updates).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from kagt_jax.runtime import set_cpu_devices  # noqa: E402

set_cpu_devices(2)

import jax  # noqa: E402
import numpy as np  # noqa: E402
from packing_ab import ab_args, ab_header, variant_configs  # noqa: E402  (bench/)

from kagt_jax.config import Config  # noqa: E402
from kagt_jax.provenance import loaded_commit  # noqa: E402
from kagt_jax.training.loop import init_state, run_epoch, seed_keys, setup, validate  # noqa: E402

SETTINGS = (1, 2)


def ab(cfg: Config, epochs: int) -> dict:
    alpha = np.float32(cfg.train.alpha)
    root = seed_keys(cfg.train.seed)[1]
    runs = {}
    for k in SETTINGS:
        su = setup(cfg, devices=k)
        st = init_state(cfg, su.steps)
        t0 = time.perf_counter()
        st, _ = run_epoch(su.programs, st, su.train, su.dtrain_all, cfg, 0, alpha, root)
        jax.block_until_ready(validate(su.programs, st.variables, su.val, su.dval, cfg))
        runs[k] = {"su": su, "state": st, "first_s": time.perf_counter() - t0, "times": []}
    for e in range(1, epochs + 1):
        for k in SETTINGS if e % 2 else SETTINGS[::-1]:  # alternate who goes first
            r, su = runs[k], runs[k]["su"]
            t0 = time.perf_counter()
            r["state"], losses = run_epoch(su.programs, r["state"], su.train, su.dtrain_all,
                                           cfg, e, alpha, root)
            np.asarray(losses)
            r["val"] = float(validate(su.programs, r["state"].variables, su.val, su.dval, cfg))
            r["times"].append(time.perf_counter() - t0)
    one, two = (np.asarray(runs[k]["times"]) for k in SETTINGS)
    d0 = jax.local_devices()[0]
    diff = max(float(np.max(np.abs(np.asarray(x) - np.asarray(jax.device_put(y, d0)))))
               for x, y in zip(jax.tree_util.tree_leaves(runs[1]["state"].params),
                               jax.tree_util.tree_leaves(runs[2]["state"].params), strict=True))
    return {"one_device_s": float(np.median(one)), "two_devices_s": float(np.median(two)),
            "ratio_two_over_one": float(np.median(two / one)),
            "first_epoch_s": {str(k): runs[k]["first_s"] for k in SETTINGS},
            "max_param_diff": diff, "updates": runs[1]["su"].steps * (epochs + 1),
            "val_nll": {str(k): runs[k]["val"] for k in SETTINGS},
            "one_device_epochs_s": one.tolist(), "two_devices_epochs_s": two.tolist()}


def main() -> None:
    a = ab_args(__doc__)
    out = ab_header(a, commit=loaded_commit() or "unknown")
    print(f"{'variant':<10}{'1 device s':>12}{'2 devices s':>13}{'2/1':>8}"
          f"{'first epoch 1 / 2 s':>22}{'param diff':>12}{'val NLL 1 / 2':>20}")
    for v, cfg in variant_configs(a):
        r = ab(cfg, a.epochs)
        out["variants"][v] = r
        f = r["first_epoch_s"]
        print(f"{v:<10}{r['one_device_s']:>12.3f}{r['two_devices_s']:>13.3f}"
              f"{r['ratio_two_over_one']:>8.3f}{f['1']:>13.1f} / {f['2']:<6.1f}"
              f"{r['max_param_diff']:>12.1e}"
              f"{r['val_nll']['1']:>11.4f} / {r['val_nll']['2']:.4f}", flush=True)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
