"""Alpha x seed sweeps: on every core (one solo run per worker process) or vmapped on a device.

    from kagt_jax.config import load_config
    from kagt_jax.training.sweep import train_sweep
    res = train_sweep(load_config("configs/kagt.toml"), alphas=[0.1, 0.3, 0.5], seeds=[0, 1],
                      root="runs/sweep-hotel")   # one run folder per member (bin/eval.py --run)

A member uses the config with ``train.alpha`` and ``train.seed`` replaced; the shuffle
(``train.data_seed``) is shared, so each member equals the same config trained alone.
``mode``: ``"processes"`` runs the members through the run queue (``kagt_jax.training.queue``),
``workers`` at a time, each pinned to a core, resumable (finished members are skipped,
interrupted ones continue from their checkpoint); ``"vmap"`` trains all members in one
jitted program on one device; ``"auto"`` (default) picks ``vmap`` on an accelerator and
``processes`` on the CPU, where a vmapped member costs more than a solo one
(docs/decisions.md, "Throughput").
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import Config
from kagt_jax.errors import UserError
from kagt_jax.names import RunName
from kagt_jax.training.checkpoint_spec import state_template
from kagt_jax.training.loop import (
    TrainingDiverged,
    check_finite,
    history_row,
    init_state,
    make_optimizer,
    seed_keys,
    setup,
    train_epoch,
)
from kagt_jax.training.queue import RunSpec, run_queue
from kagt_jax.training.rundir import RunDir


def member_config(cfg: Config, alpha: float, seed: int) -> Config:
    return cfg.replace(train={"alpha": float(alpha), "seed": int(seed)})


def stack_members(cfg: Config, members, steps: int):
    """``(state, alpha [M], loss_roots [M, 2])`` for ``members = [(alpha, seed), ...]``."""
    # The static fields (optimizer, apply_fn) must be equal for the states to stack: one each.
    tx = make_optimizer(cfg, steps)
    states = [init_state(cfg, steps, seed=s, tx=tx) for _, s in members]
    states = [st.replace(apply_fn=states[0].apply_fn) for st in states]
    state = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *states)
    alpha = jnp.asarray([a for a, _ in members], jnp.float32)
    roots = jnp.stack([seed_keys(s)[1] for _, s in members])
    return state, alpha, roots


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tree)


def sweep_mode(mode: str = "auto") -> str:
    if mode == "auto":
        return "vmap" if jax.default_backend() in ("gpu", "tpu") else "processes"
    if mode not in ("vmap", "processes"):
        raise UserError(f"unknown sweep mode {mode!r} (auto, vmap or processes)")
    return mode


def sweep_specs(cfg: Config, alphas, seeds):
    return [RunSpec(member_config(cfg, a, s)) for a, s in
            itertools.product([float(a) for a in alphas], [int(s) for s in seeds])]


def train_sweep(cfg: Config, alphas, seeds, data_root=None, progress: bool = False,
                epochs: int | None = None, mode: str = "auto", workers: int | None = None,
                root=None, log=None, backend="local", address: str | None = None) -> dict:
    """Train all ``len(alphas) * len(seeds)`` members.

    Returns ``{"members": [{"alpha", "seed", "config", "history", "best_epoch", "best_val",
    "best_state"}], "wall_s", "mode"}``; ``best_state`` is the member's train state (numpy)
    at its best validation epoch. ``mode="processes"`` writes the member run folders under
    ``root`` (default ``runs/sweep-<scene>``); ``data_root`` must then be the default one
    (the worker processes read ``$KAGT_DATA_ROOT``). ``backend``/``address``: where the
    ``processes`` members train (``kagt_jax.training.backends``: ``"ray"`` makes each member a
    Ray task; ``root`` must then be a folder every node shares). The ``vmap`` mode trains on
    this process's device and takes neither.
    """
    if epochs is not None:
        cfg = cfg.replace(train={"epochs": epochs})
    if sweep_mode(mode) == "processes":
        return _sweep_processes(cfg, alphas, seeds, data_root, workers, root, log, progress,
                                backend, address)
    if backend != "local":
        raise UserError(f"backend {backend!r} needs mode='processes' (a vmapped sweep trains "
                         "on this process's device)")
    members = list(itertools.product([float(a) for a in alphas], [int(s) for s in seeds]))
    ctx = setup(cfg, data_root, members=True)
    train_s, n_steps = ctx.train, ctx.steps
    state, alpha, roots = stack_members(cfg, members, n_steps)
    M = len(members)
    hist = [[] for _ in range(M)]
    best = [{"epoch": -1, "val_loss": math.inf, "state": None} for _ in range(M)]
    t_run = time.perf_counter()

    def check(losses, epoch):
        for m, (a, s) in enumerate(members):
            check_finite(losses.loss[:, m], epoch, n_steps, what=f"member alpha={a:g} seed={s}: ")

    for epoch in range(cfg.train.epochs):
        t0 = time.perf_counter()
        state, losses, val, took = train_epoch(ctx, state, epoch, alpha, roots,
                                               lambda ls, e=epoch: check(ls, e))
        val = np.asarray(val)
        for m in range(M):
            v = float(val[m])
            if not math.isfinite(v):
                raise TrainingDiverged(f"member {members[m]}: non-finite validation loss at "
                                       f"epoch {epoch}")
            improved = v < best[m]["val_loss"]
            if improved:
                best[m] = {"epoch": epoch, "val_loss": v, "state": _take(state, m)}
            mine = jax.tree_util.tree_map(lambda x, m=m: x[:, m], losses)
            hist[m].append(history_row(cfg, epoch, mine, v, M * train_s.num_windows,
                                       took, time.perf_counter() - t0, improved))
        if progress:
            print(f"sweep epoch {epoch + 1}/{cfg.train.epochs}: val "
                  + " ".join(f"{float(x):.3f}" for x in val), flush=True)
    out = []
    for m, (a, s) in enumerate(members):
        out.append({"alpha": a, "seed": s, "config": member_config(cfg, a, s),
                    "history": hist[m], "best_epoch": best[m]["epoch"],
                    "best_val": best[m]["val_loss"], "best_state": best[m]["state"]})
    return {"members": out, "wall_s": time.perf_counter() - t_run, "mode": "vmap"}


def _sweep_processes(cfg, alphas, seeds, data_root, workers, root, log, progress,
                     backend="local", address=None) -> dict:
    env = {"KAGT_DATA_ROOT": str(data_root)} if data_root is not None else None
    root = Path(root or f"runs/sweep-{cfg.scene}")
    specs = sweep_specs(cfg, alphas, seeds)
    t_run = time.perf_counter()
    say = log or (print if progress else (lambda _m: None))
    st = run_queue(specs, root, None, workers, log=say,
                   table_every_s=60.0 if (progress or log) else None, env=env,
                   backend=backend, address=address)
    bad = {k: v for k, v in st.items() if v != "done"}
    if bad:
        raise RuntimeError("sweep members did not finish: "
                           + "; ".join(f"{k}: {v}" for k, v in bad.items()))
    out = []
    for spec in specs:
        mcfg = spec.cfg()
        run = RunDir(root / spec.name)
        best = run.read_best()
        # The structure is all restore needs (as load_run_variables does): no data loading.
        _, state = run.restore(state_template(mcfg), best["epoch"])
        run.close()
        out.append({"alpha": mcfg.train.alpha, "seed": mcfg.train.seed, "config": mcfg,
                    "history": run.read_history(), "best_epoch": best["epoch"],
                    "best_val": best["val_loss"], "path": str(run.path),
                    "best_state": jax.tree_util.tree_map(np.asarray, state)})
    return {"members": out, "wall_s": time.perf_counter() - t_run, "mode": "processes"}


def write_runs(result: dict, root) -> list[Path]:
    """Write each member as a run folder ``<root>/<scene>-<variant>-a<alpha>-s<seed>``."""
    paths = []
    for mem in result["members"]:
        cfg = mem["config"]
        p = Path(root) / str(RunName.of(cfg))
        run = RunDir(p)
        run.write_config(cfg)
        run.write_history(mem["history"])
        run.save(mem["best_epoch"], mem["best_state"], mem["best_val"])
        run.close()  # commits the save
        run.write_best({"epoch": mem["best_epoch"], "val_loss": mem["best_val"]})
        paths.append(p)
    return paths
