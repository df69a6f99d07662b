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
jitted program on one device (``Members``: one pytree of states, alphas and loss roots with a
member axis, initialised by one ``jax.vmap``), each member's run folder saved every epoch
and resumed alike when ``root`` is given, a diverged member masked while the others go on;
``"auto"`` (default) picks ``vmap`` on an accelerator and ``processes`` on the CPU, where a
vmapped member costs more than a solo one (docs/decisions.md, "Throughput").
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path

import flax
import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import Config
from kagt_jax.errors import UserError
from kagt_jax.model.network import init_variables, model_of
from kagt_jax.names import RunName
from kagt_jax.training.checkpoint_spec import state_template
from kagt_jax.training.loop import (
    TrainingDiverged,
    history_row,
    make_optimizer,
    seed_keys,
    setup,
    train_epoch,
)
from kagt_jax.training.queue import RunSpec, run_queue
from kagt_jax.training.resume import NO_BEST, best_of
from kagt_jax.training.rundir import RunDir
from kagt_jax.training.steps import TrainState, member_conv


def member_config(cfg: Config, alpha: float, seed: int) -> Config:
    return cfg.replace(train={"alpha": float(alpha), "seed": int(seed)})


@flax.struct.dataclass
class Members:
    """A vmapped sweep's members as one pytree, each leaf with a leading member axis
    ``[M]``: their train states, alphas and loss-stream roots (typed keys)."""

    state: TrainState
    alpha: jax.Array
    loss_root: jax.Array


def stack_members(cfg: Config, members, steps: int, conv: str = "conv") -> Members:
    """The initial ``Members`` of ``members = [(alpha, seed), ...]``: every member's state
    initialised at once, ``jax.vmap`` of ``init_state``'s initialisation over the members'
    init keys (the same numbers as initialising each alone: tests/lib/test_train.py).
    ``conv``: the TXP-CNN's form of the states' ``apply_fn`` (``steps.member_conv``)."""
    tx = make_optimizer(cfg, steps)  # one optimizer: the static fields of the states agree
    model = model_of(cfg, conv=conv)

    def one(key):
        v = init_variables(model, key, obs_len=cfg.data.obs_len)
        st = TrainState.create(apply_fn=model.apply, params=v["params"], tx=tx,
                               batch_stats=v["batch_stats"])
        return st.replace(step=jnp.zeros((), jnp.int32))

    keys = jnp.stack([seed_keys(s)[0] for _, s in members])
    return Members(state=jax.vmap(one)(keys),
                   alpha=jnp.asarray([a for a, _ in members], jnp.float32),
                   loss_root=jnp.stack([seed_keys(s)[1] for _, s in members]))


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
                root=None, log=None, backend="local", address: str | None = None,
                conv: str = "auto") -> dict:
    """Train all ``len(alphas) * len(seeds)`` members.

    Returns ``{"members": [{"alpha", "seed", "config", "history", "best_epoch", "best_val",
    "best_state"}], "wall_s", "mode"}``; ``best_state`` is the member's train state (numpy)
    at its best validation epoch. ``mode="processes"`` writes the member run folders under
    ``root`` (default ``runs/sweep-<scene>``); ``data_root`` must then be the default one
    (the worker processes read ``$KAGT_DATA_ROOT``). ``backend``/``address``: where the
    ``processes`` members train (``kagt_jax.training.backends``: ``"ray"`` makes each member a
    Ray task; ``root`` must then be a folder every node shares). The ``vmap`` mode trains on
    this process's device and takes neither; ``conv`` is its members' TXP-CNN form
    (``steps.member_conv``: ``"auto"``, ``"conv"`` or ``"matmul"``).
    """
    if epochs is not None:
        cfg = cfg.replace(train={"epochs": epochs})
    if sweep_mode(mode) == "processes":
        return _sweep_processes(cfg, alphas, seeds, data_root, workers, root, log, progress,
                                backend, address)
    if backend != "local":
        raise UserError(f"backend {backend!r} needs mode='processes' (a vmapped sweep trains "
                         "on this process's device)")
    return _sweep_vmap(cfg, alphas, seeds, data_root, root, progress, member_conv(conv))


def _open_members(runs, mcfgs, init: Members) -> tuple[int, Members, list, list, dict]:
    """Open the vmapped sweep's member folders: ``(start, members, histories, bests,
    diverged)``. Fresh folders get their configs; folders of an interrupted sweep are brought
    back to the newest epoch every member still training has committed (members save in
    lock step, so they differ by one epoch at most, and orbax keeps the two newest), the
    others' histories cut to it; a member recorded as diverged (``diverged.json``) stays so."""
    leaves, treedef = jax.tree_util.tree_flatten(init.state)
    started = [bool(r.epochs()) for r in runs]
    if not any(started):
        for run, c in zip(runs, mcfgs, strict=True):
            run.write_config(c)
            run.write_history([])
            (run.path / "diverged.json").unlink(missing_ok=True)
        return 0, init, [[] for _ in runs], [dict(NO_BEST) for _ in runs], {}
    for run, c in zip(runs, mcfgs, strict=True):
        if (run.path / "config.json").is_file() and run.read_config().to_dict() != c.to_dict():
            raise UserError(f"{run.path}: a sweep member of another config is there; resume "
                            "with the same config or choose another root")
    diverged = {m: json.loads((r.path / "diverged.json").read_text())
                for m, r in enumerate(runs) if (r.path / "diverged.json").is_file()}
    live = [m for m in range(len(runs)) if m not in diverged]
    if not all(started[m] for m in live):
        raise UserError(f"{runs[0].path.parent}: some members of this sweep have no committed "
                        "checkpoint and others do; start again with another root")
    epoch = min(runs[m].latest_epoch() for m in live) if live else 0
    like = jax.tree_util.tree_unflatten(treedef, [np.asarray(x[0]) for x in leaves])
    states, hists, bests = [], [], []
    for m, run in enumerate(runs):
        latest = run.latest_epoch()
        e = -1 if latest is None else min(epoch, latest)  # -1: diverged before a save
        st = run.restore(like, e)[1] if e >= 0 else _take(init.state, m)
        hist = [h for h in run.read_history() if h["epoch"] <= e]
        run.keep_only([x for x in run.epochs() if x <= e])
        run.write_history(hist)
        states.append(jax.tree_util.tree_leaves(st))
        hists.append(hist)
        bests.append(best_of(hist))
    stacked = [jnp.asarray(np.stack(xs)) for xs in zip(*states, strict=True)]
    return (epoch + 1, init.replace(state=jax.tree_util.tree_unflatten(treedef, stacked)),
            hists, bests, diverged)


def _sweep_vmap(cfg: Config, alphas, seeds, data_root, root, progress, conv) -> dict:
    """The vmapped sweep (``train_sweep``'s ``mode="vmap"``): every member in one program on
    this process's device. ``root``: each member is also a run folder there
    (``<root>/<RunName>``), saved after every epoch and resumed from by the same call; else
    nothing is written. A member whose loss or validation loss is not finite is masked from
    then on (its best epoch kept; ``"diverged"`` says when and why, and its folder's
    ``diverged.json``) while the others go on; ``TrainingDiverged`` when none is left."""
    members = list(itertools.product([float(a) for a in alphas], [int(s) for s in seeds]))
    mcfgs = [member_config(cfg, a, s) for a, s in members]
    ctx = setup(cfg, data_root, members=True, conv=conv)
    train_s, n_steps = ctx.train, ctx.steps
    init = stack_members(cfg, members, n_steps, conv)
    M = len(members)
    runs = [RunDir(Path(root) / str(RunName.of(c))) for c in mcfgs] if root else None
    if runs:
        start, mem, hist, bests, diverged = _open_members(runs, mcfgs, init)
    else:
        start, mem, hist, bests, diverged = 0, init, [[] for _ in range(M)], \
            [dict(NO_BEST) for _ in range(M)], {}
    best_state = [None] * M
    if runs:  # the best states of a resumed sweep, from their checkpoints
        like = _take(init.state, 0)
        for m, run in enumerate(runs):
            if bests[m]["epoch"] >= 0:
                best_state[m] = run.restore(like, bests[m]["epoch"])[1]
    t_run = time.perf_counter()
    try:
        for epoch in range(start, cfg.train.epochs):
            t0 = time.perf_counter()
            state, losses, val, took = train_epoch(ctx, mem.state, epoch, mem.alpha,
                                                   mem.loss_root, lambda _ls: None)
            mem = mem.replace(state=state)
            val = np.asarray(val)
            for m, (a, s) in enumerate(members):
                if m in diverged:
                    continue
                v, ls = float(val[m]), losses.loss[:, m]
                if not (np.all(np.isfinite(ls)) and math.isfinite(v)):
                    j = int(np.argmax(~np.isfinite(ls))) if not np.all(np.isfinite(ls)) else None
                    diverged[m] = {"epoch": epoch, "reason": (
                        f"non-finite loss at epoch {epoch}, step {j}" if j is not None else
                        f"non-finite validation loss at epoch {epoch}")}
                    if runs:
                        (runs[m].path / "diverged.json").write_text(json.dumps(diverged[m]))
                    if progress:
                        print(f"sweep member alpha={a:g} seed={s}: {diverged[m]['reason']}; "
                              "masked, its best epoch kept", flush=True)
                    continue
                improved = v < bests[m]["val_loss"]
                mine = jax.tree_util.tree_map(lambda x, m=m: x[:, m], losses)
                row = history_row(cfg, epoch, mine, v, M * train_s.num_windows, took,
                                  time.perf_counter() - t0, improved)
                hist[m].append(row)
                if improved:
                    bests[m] = {"epoch": epoch, "val_loss": v}
                    best_state[m] = _take(mem.state, m)
                if runs:
                    if runs[m].commit() and bests[m]["epoch"] <= runs[m].latest_epoch():
                        runs[m].write_best(bests[m])
                    runs[m].append_history(row)
                    runs[m].save(epoch, _take(mem.state, m), v)
            if len(diverged) == M:
                raise TrainingDiverged("every member of the sweep diverged: " + "; ".join(
                    f"alpha={members[m][0]:g} seed={members[m][1]}: {d['reason']}"
                    for m, d in sorted(diverged.items())))
            if progress:
                print(f"sweep epoch {epoch + 1}/{cfg.train.epochs}: val "
                      + " ".join(f"{float(x):.3f}" for x in val), flush=True)
    finally:
        for m, run in enumerate(runs or ()):
            run.commit()
            if bests[m]["epoch"] >= 0:
                run.write_best(bests[m])
            run.close()
    out = []
    for m, (a, s) in enumerate(members):
        out.append({"alpha": a, "seed": s, "config": mcfgs[m], "history": hist[m],
                    "best_epoch": bests[m]["epoch"], "best_val": bests[m]["val_loss"],
                    "best_state": best_state[m], "diverged": diverged.get(m),
                    **({"path": str(runs[m].path)} if runs else {})})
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
