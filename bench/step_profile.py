#!/usr/bin/env python
"""Where a training step's time goes: forward and forward+backward of the model alone.

    python bench/step_profile.py [--variants base,st_graph] [--shapes 64x4,32x8,16x16,128x8]

For each variant and micro-batch shape ``B x N`` (windows x pedestrian slots; ``iid``
training uses about 256 slots per micro-batch), the median wall time of the jitted forward
pass in training mode and of forward+backward with the window NLL, after compilation. The
``base-2txp`` row applies two TXP-CNN convolutions instead of five (their share of the
step). ``--alpha A`` adds the MMD term of training with alpha > 0.
``--small-group 0`` sends every attention group through the batched-matmul route
(the code before the block-diagonal route for small groups). Pin it to one core
(``taskset -c 0``) for the per-core figures in docs/decisions.md.
"""

from __future__ import annotations

import argparse
import time

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from kagt_jax.config import Config  # noqa: E402
from kagt_jax.model import attention  # noqa: E402
from kagt_jax.model.losses import mmd_loss, nll_per_window  # noqa: E402
from kagt_jax.model.network import TrajectoryModel  # noqa: E402
from kagt_jax.training.loop import init_state  # noqa: E402


def per_call_ms(f, *args, n: int = 50) -> float:
    jax.block_until_ready(f(*args))
    t = time.perf_counter()
    for _ in range(n):
        r = f(*args)
    jax.block_until_ready(r)
    return (time.perf_counter() - t) / n * 1e3


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--variants", default="base,base-2txp,st_graph")
    p.add_argument("--shapes", default="64x4,32x8,16x16,128x8")
    p.add_argument("--alpha", type=float, default=0.0,
                   help="add alpha * MMD, as training with alpha > 0 does (default: NLL only)")
    p.add_argument("--small-group", type=int, default=None,
                   help="kagt_jax.model.attention.SMALL_GROUP (default: the module's)")
    a = p.parse_args()
    if a.small_group is not None:
        attention.SMALL_GROUP = a.small_group
    print(f"{'variant':<11}{'B x N':>9}{'slots':>7}{'fwd ms':>9}{'fwd+bwd ms':>12}")
    for v in a.variants.split(","):
        variant, n_txp = ("base", 2) if v == "base-2txp" else (v, 5)
        cfg = Config(scene="hotel").replace(model={"variant": variant, "n_txpcnn": n_txp})
        model = TrajectoryModel(cfg.model)
        st = init_state(cfg, 10)
        for shape in a.shapes.split(","):
            B, N = (int(x) for x in shape.split("x"))
            rel = jax.random.normal(jax.random.PRNGKey(0), (B, 20, N, 2)) * 0.3
            mask = jnp.ones((B, N))

            def fwd(params, stats, rel, mask, model=model, B=B, cfg=cfg):
                out, upd = model.apply({"params": params, "batch_stats": stats}, rel[:, :8],
                                       mask, train=True, mutable=["batch_stats"],
                                       obs_pos=jnp.cumsum(rel[:, :8], axis=1))
                loss = jnp.sum(nll_per_window(out, rel[:, 8:], mask))
                if a.alpha:  # the training step's MMD term (kagt_jax.training.loop.make_micro)
                    mmd = mmd_loss(jax.random.PRNGKey(1), out, rel[:, 8:], mask, cfg.train.mmd_max)
                    loss = loss + a.alpha * B * mmd
                return loss, upd

            args = (st.params, st.batch_stats, rel, mask)
            f = per_call_ms(jax.jit(fwd), *args)
            g = per_call_ms(jax.jit(jax.value_and_grad(fwd, has_aux=True)), *args)
            print(f"{v:<11}{shape:>9}{B * N:>7}{f:>9.2f}{g:>12.2f}", flush=True)


if __name__ == "__main__":
    main()
