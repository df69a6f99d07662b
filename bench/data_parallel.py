#!/usr/bin/env python
"""One ``iid`` training run on one CPU device against the same run on two (both cores).

    python bench/data_parallel.py [--variant base] [--alpha 0] [--scene hotel] [--epochs 2]

Sets ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` itself. Per setting: the first
epoch (compiles) and the median of the next ``--epochs`` epochs, and the largest parameter
difference between the two after the same epochs (float32 rounding only). Later epochs can
still compile: a shape sent to a device for the first time compiles for that device.
"""

from __future__ import annotations

import argparse
import time

from kagt_jax.runtime import set_cpu_devices  # noqa: E402

set_cpu_devices(2)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from kagt_jax.config import Config  # noqa: E402
from kagt_jax.training.loop import (  # noqa: E402
    StepPrograms,
    init_state,
    load_data,
    replicate,
    run_epoch,
    seed_keys,
    steps_per_epoch,
    to_device,
)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--variant", default="base")
    p.add_argument("--alpha", type=float, default=0.0)
    p.add_argument("--scene", default="hotel")
    p.add_argument("--epochs", type=int, default=2)
    a = p.parse_args()
    cfg = Config(scene=a.scene).replace(model={"variant": a.variant},
                                        train={"alpha": a.alpha, "batching": "iid"})
    tr, _ = load_data(cfg)
    spe = steps_per_epoch(tr, cfg)
    comp = StepPrograms(cfg)
    alpha, root = jnp.float32(a.alpha), seed_keys(cfg.train.seed)[1]
    final = {}
    for name, data in (("1 device", to_device(tr, cfg.data.buckets)),
                       ("2 devices", replicate(tr, cfg.data.buckets, jax.local_devices()[:2]))):
        st = init_state(cfg, spe)
        times = []
        for e in range(a.epochs + 1):
            t = time.perf_counter()
            st, losses = run_epoch(comp, st, tr, data, cfg, e, alpha, root)
            np.asarray(losses)
            times.append(time.perf_counter() - t)
        final[name] = st.params
        print(f"{name:<10} first epoch {times[0]:.2f} s, then {np.median(times[1:]):.3f} s "
              f"per epoch ({a.variant}, {a.scene}, alpha {a.alpha:g})", flush=True)
    diff = max(float(jnp.max(jnp.abs(x - jax.device_put(y, jax.local_devices()[0]))))
               for x, y in zip(jax.tree_util.tree_leaves(final["1 device"]),
                               jax.tree_util.tree_leaves(final["2 devices"]), strict=True))
    print(f"largest parameter difference after {a.epochs + 1} epochs: {diff:.1e}")


if __name__ == "__main__":
    main()
