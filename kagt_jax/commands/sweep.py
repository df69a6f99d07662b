"""Train an alpha x seed sweep on every core: one run folder per member, resumable.

    python bin/sweep.py --scene hotel --alphas 0.1,0.3,0.5 --seeds 0,1,2
    python bin/sweep.py --scene eth --model s_graph --alphas 0,0.3 --seeds 0 --workers 2
    python bin/sweep.py --scene hotel --alphas 0.1,0.3,0.5 --seeds 0,1,2 --status
    python bin/sweep.py --scene hotel --alphas 0.1,0.3,0.5 --seeds 0,1,2 --backend ray \
        --address auto --root /shared/kagt/sweep-hotel          # each member a Ray task
    python bin/sweep.py --scene hotel --alphas 0.1,0.3,0.5 --seeds 0,1 --mode vmap  # one program

Each member is the config (``--config``, default the paper's) with ``train.alpha`` and
``train.seed`` replaced, trained as ``bin/train.py`` in ``<root>/<scene>-<model>-a<alpha>-s<seed>``
(default root ``runs/sweep-<scene>``), ``--workers`` at a time (default: the cores this
process may use), each pinned to its own core. Run it again after an interruption: finished
members are skipped and interrupted ones continue from their latest checkpoint. Evaluate
with ``python bin/eval.py --run <root>/*``. ``--mode vmap`` trains every member in one
vmapped program on this process's device instead (an accelerator's choice; ``auto`` picks it
there), the same folders saved every epoch and resumed alike, a member that diverges masked
while the others go on (``kagt_jax.training.sweep``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kagt_jax.commands.options import add_backend, backend_kw, floats, ints
from kagt_jax.errors import UserError
from kagt_jax.variants import VARIANTS


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--config", default=None, help="a configs/*.toml file (default: the paper's)")
    p.add_argument("--scene", default=None)
    p.add_argument("--model", default=None, choices=list(VARIANTS))
    p.add_argument("--alphas", required=True, type=floats, help="comma list, e.g. 0.1,0.3,0.5")
    p.add_argument("--seeds", default=[0], type=ints, help="comma list (default 0)")
    p.add_argument("--epochs", type=int, default=None)
    p.add_argument("--max-train-windows", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="default: available cores")
    p.add_argument("--root", default=None, help="default runs/sweep-<scene>")
    p.add_argument("--status", action="store_true", help="only print the members' status")
    p.add_argument("--mode", default="processes", choices=("processes", "vmap", "auto"),
                   help="processes (default): one process a member; vmap: all in one program")
    add_backend(p)
    return p.parse_args(argv)


def main(argv=None) -> int:
    try:
        a = parse_args(argv)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from kagt_jax.config import load_config, validate
    from kagt_jax.training.queue import best_vals, run_queue, status, status_table
    from kagt_jax.training.sweep import sweep_mode, sweep_specs, train_sweep

    try:
        cfg = load_config(a.config)
        over = {"train": {}, "model": {}}
        if a.epochs is not None:
            over["train"]["epochs"] = a.epochs
        if a.max_train_windows is not None:
            over["train"]["max_train_windows"] = a.max_train_windows
        if a.model:
            over["model"]["variant"] = a.model
        cfg = cfg.replace(**over, **({"scene": a.scene} if a.scene else {}))
        validate(cfg)
        if any(x < 0 for x in a.alphas):
            raise UserError(f"alphas must be >= 0 (got {a.alphas})")
        if a.workers is not None and a.workers < 1:
            raise UserError(f"--workers must be >= 1 (got {a.workers})")
        kw = backend_kw(a)
        if a.mode == "vmap" and kw.get("backend", "local") != "local":
            raise UserError("--mode vmap trains on this process's device: no --backend ray")
        specs = sweep_specs(cfg, a.alphas, a.seeds)
        for spec in specs:  # every member's config, before any worker starts
            validate(spec.cfg())
    except (UserError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    root = Path(a.root or f"runs/sweep-{cfg.scene}")
    if a.status:
        print(status_table(status(specs, root), best_vals(specs, root)))
        return 0
    print(f"sweep of {len(specs)} members ({cfg.model.variant}, {cfg.scene}) -> {root}",
          flush=True)
    if sweep_mode(a.mode) == "vmap":
        res = train_sweep(cfg, a.alphas, a.seeds, mode="vmap", root=root, progress=True)
        for m in res["members"]:
            d = m["diverged"]
            print(f"alpha {m['alpha']:g} seed {m['seed']}: best epoch {m['best_epoch']}, val "
                  f"{m['best_val']:.4f}" + (f" (diverged: {d['reason']})" if d else ""))
        print(f"evaluate with: python bin/eval.py --run {root}/*")
        return 0 if not any(m["diverged"] for m in res["members"]) else 1
    st = run_queue(specs, root, None, a.workers, log=lambda m: print(m, flush=True),
                   table_every_s=60.0, **kw)
    print(status_table(st, best_vals(specs, root)))
    if all(v == "done" for v in st.values()):
        print(f"evaluate with: python bin/eval.py --run {root}/*")
        return 0
    return 1



def cli() -> int:
    """The ``kagt-sweep`` entry point (and ``bin/sweep.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
