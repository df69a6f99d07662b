#!/usr/bin/env python
"""The candidate measurements behind the training-parity fix, from committed run summaries.

    python scripts/parity_diagnostics.py [results/diagnostics/*]   # table of runs vs reference
    python scripts/parity_diagnostics.py --bn-scales [RUN ...]     # BatchNorm scales
    python scripts/parity_diagnostics.py --bn-modes hotel [RUN ...]  # val NLL vs BN statistics
    python scripts/parity_diagnostics.py --from-released hotel     # released weights: stable?

Each folder holds a run's ``config.json`` and ``metrics.jsonl``; the table gives its batching
and BatchNorm scale init, best validation NLL, median and sd of validation NLL over epochs
200-249, and the training NLL of the last 5 epochs, beside the reference run of its scene
(``curves.json``). ``--bn-scales`` prints the BatchNorm scales of the released weights and of
the given runs' best checkpoints (``ckpt/best`` or ``best.npz``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np  # noqa: E402

from kagt_repro.parity import reference_curves, tail_stats  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def table(folders) -> None:
    ref = reference_curves()
    print(f"{'run':<24}{'batching':>10}{'bn init':>9}{'best val':>10}{'ref':>8}"
          f"{'med 200-249':>13}{'ref':>8}{'sd':>7}{'ref':>7}{'train 245-249':>15}{'ref':>8}")
    for f in folders:
        f = Path(f)
        cfg = json.loads((f / "config.json").read_text())
        rows = [json.loads(x) for x in (f / "metrics.jsonl").read_text().splitlines() if x]
        v = np.array([r["val_loss"] for r in rows])
        t = np.array([r["train_nll"] for r in rows])
        r = ref[cfg["scene"]]
        med, sd = tail_stats(v)
        rmed, rsd = tail_stats(np.asarray(r["val_nll"]))
        print(f"{f.name:<24}{cfg['train']['batching']:>10}"
              f"{cfg['model'].get('bn_scale_init', 'ones'):>9}{v.min():>10.3f}"
              f"{r['best_val_nll']:>8.3f}{med:>13.3f}{rmed:>8.3f}{sd:>7.3f}{rsd:>7.3f}"
              f"{t[-5:].mean():>15.3f}{np.mean(r['train_nll'][-5:]):>8.3f}")


def bn_scales(runs) -> None:
    from kagt_jax.model.weights import load_social_stgcnn
    from kagt_jax.training.rundir import load_run_variables

    layers = ("tcn_bn1", "tcn_bn2", "res_bn")
    srcs = [(f"released {s}", load_social_stgcnn(s)) for s in ("eth", "hotel", "univ",
                                                                "zara1", "zara2")]
    srcs += [(Path(p).name, load_run_variables(p)[1]) for p in runs]
    for name, v in srcs:
        print(f"{name:<26}" + "  ".join(
            f"{lay} " + " ".join(f"{x:5.2f}" for x in np.asarray(v["params"][lay]["scale"]))
            for lay in layers))


def bn_modes(scene: str, runs) -> None:
    """Validation NLL of each model under different BatchNorm statistics."""
    import jax
    import jax.numpy as jnp

    from kagt_jax.config import ModelConfig
    from kagt_jax.data import eval_plan, load_split, make_batch
    from kagt_jax.model.losses import nll_per_window
    from kagt_jax.model.network import TrajectoryModel
    from kagt_jax.model.weights import load_social_stgcnn
    from kagt_jax.training.rundir import load_run_variables

    val, tr = load_split(scene, "val"), load_split(scene, "train")

    def nll(mcfg, v, train_mode=False):
        model = TrajectoryModel(mcfg)
        tot = 0.0
        for idx, n in eval_plan(val, (4, 8, 16, 32, 64), 4096):
            b = make_batch(val, idx, n)
            if train_mode:  # each window's own statistics
                out, _ = model.apply(v, b.rel[:, :8], b.mask, train=True,
                                     mutable=["batch_stats"])
            else:
                out = model.apply(v, b.rel[:, :8], b.mask, train=False)
            tot += float(jnp.sum(nll_per_window(out, b.rel[:, 8:], b.mask)))
        return tot / val.num_windows

    def stats(mcfg, v, seed, pooled):
        rng = np.random.default_rng(seed)
        b = make_batch(tr, rng.choice(tr.num_windows, 300, replace=False), 64)
        if pooled:  # one update with momentum 1: the pooled statistics of the 300 windows
            m = TrajectoryModel(dataclasses.replace(mcfg, bn_stats="batch", bn_momentum=1.0))
            w = None
        else:  # the average of the 300 windows' own statistics
            m, w = TrajectoryModel(mcfg), jnp.full((300,), 1 / 300, jnp.float32)
        _, u = m.apply(v, b.rel[:, :8], b.mask, train=True, mutable=["batch_stats"],
                       bn_weights=w)
        return {"params": v["params"], "batch_stats": u["batch_stats"]}

    srcs = [(f"released {scene}", ModelConfig(variant="base"), load_social_stgcnn(scene))]
    for p in runs:
        cfg, v = load_run_variables(p)
        srcs.append((Path(p).name, cfg.model, v))
    print(f"validation NLL on {scene}/val under different BatchNorm statistics")
    print(f"{'model':<24}{'running':>9}{'avg300 a':>10}{'avg300 b':>10}{'pooled300':>11}"
          f"{'own window':>12}")
    for name, mcfg, v in srcs:
        v = jax.tree_util.tree_map(jnp.asarray, v)
        row = [nll(mcfg, v), nll(mcfg, stats(mcfg, v, 0, False)),
               nll(mcfg, stats(mcfg, v, 1, False)), nll(mcfg, stats(mcfg, v, 0, True)),
               nll(mcfg, v, True)]
        print(f"{name:<24}" + "".join(f"{x:>10.3f}" for x in row))


def from_released(scene: str, epochs: int = 12, lr: float = 0.002) -> None:
    """Train the released weights further with this repo's trainer (iid batches, lr 0.002)
    and print training / validation NLL and the first BatchNorm's scales per epoch."""
    import jax
    import jax.numpy as jnp

    from kagt_jax.config import Config
    from kagt_jax.model.weights import load_social_stgcnn
    from kagt_jax.training.loop import init_state, run_epoch, seed_keys, setup, validate

    cfg = Config(scene=scene).replace(model={"variant": "base"},
                                      train={"alpha": 0.0, "batching": "mixed", "lr": lr})
    su = setup(cfg)
    tr, va, spe, tx = su.train, su.val, su.steps, su.tx
    comp, dtr, dva = su.programs, su.dtrain, su.dval
    st = init_state(cfg, spe)
    v = jax.tree_util.tree_map(jnp.asarray, load_social_stgcnn(scene))
    st = st.replace(params=v["params"], batch_stats=v["batch_stats"],
                    opt_state=tx.init(v["params"]))

    def val(s):
        return float(validate(comp, s.variables, va, dva, cfg))

    print(f"released {scene}: val {val(st):.3f}")
    for e in range(epochs):
        st, losses = run_epoch(comp, st, tr, dtr, cfg, e, jnp.float32(0), seed_keys(0)[1])
        g1 = np.asarray(st["params"]["tcn_bn1"]["scale"])
        print(f"epoch {e}: train {float(np.asarray(losses.nll).mean()):.3f} val {val(st):.3f}"
              f" tcn_bn1 scale {np.round(g1, 3)}", flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("folders", nargs="*")
    p.add_argument("--bn-scales", action="store_true")
    p.add_argument("--bn-modes", metavar="SCENE", default=None,
                   help="validation NLL of the released weights and the given runs under "
                        "running, averaged (two sets of 300 training windows), pooled and "
                        "per-window BatchNorm statistics")
    p.add_argument("--from-released", metavar="SCENE", default=None,
                   help="train the released weights 12 more epochs at lr 0.002 (mixed batches)")
    a = p.parse_args(argv)
    if a.from_released:
        from_released(a.from_released)
        return 0
    if a.bn_modes:
        bn_modes(a.bn_modes, a.folders)
        return 0
    if a.bn_scales:
        bn_scales(a.folders)
        return 0
    folders = a.folders or sorted((REPO / "results" / "diagnostics").iterdir())
    table(folders)
    return 0


if __name__ == "__main__":
    sys.exit(main())
