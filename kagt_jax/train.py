"""Training: the train state, a jitted step over device-resident data, the epoch loop.

The state is a pytree ``{"params", "batch_stats", "opt_state", "step"}``. Batches are drawn
from the split held on the device (``DeviceSplit``: ``pos, rel [W, 20, N_max, 2]``,
``mask [W, N_max]``) by index (``idx [B]``, ``-1`` = filler), so a step moves only ``B``
integers to the device. Everything random derives from ``(seed, step)`` and the shuffle from
``(data_seed, epoch)``, so a resumed run continues exactly as if it had never stopped.
"""

from __future__ import annotations

import math
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .augment import augment
from .checkpoint import CheckpointError, RunDir
from .config import Config
from .data import Split, bucket_size, eval_plan, iid_plan, load_split, train_plan
from .losses import mmd_loss, nll_loss, nll_per_window, total_loss
from .model import TrajectoryModel, init_variables
from .results import save_variables_npz


class TrainingDiverged(RuntimeError):
    """A non-finite loss; the message names the epoch and step."""


class DeviceSplit(NamedTuple):
    pos: jax.Array
    rel: jax.Array
    mask: jax.Array


def to_device(split: Split, buckets, device=None) -> DeviceSplit:
    """Upload a split padded to the bucket of its largest window (to ``device``, if given)."""
    n = bucket_size(split.max_n, buckets)
    pad = n - split.max_n
    p4 = ((0, 0), (0, 0), (0, pad), (0, 0))
    arrs = (np.pad(split.pos, p4), np.pad(split.rel, p4), np.pad(split.mask, ((0, 0), (0, pad))))
    if device is None:
        return DeviceSplit(*(jnp.asarray(a) for a in arrs))
    return DeviceSplit(*(jax.device_put(a, device) for a in arrs))


def replicate(split: Split, buckets, devices) -> tuple[DeviceSplit, ...]:
    """The split on every one of ``devices`` (data-parallel ``iid`` training)."""
    return tuple(to_device(split, buckets, d) for d in devices)


def train_devices(cfg: Config, devices=None) -> list:
    """The devices one run trains on: the first local device, or ``devices`` (an int: the
    first that many local devices; a list: those), between which an ``iid`` run deals its
    micro-batches. With ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
    (``kagt_jax.runtime.set_cpu_devices``) the two cores of this machine are two CPU devices.
    One device is the default: on this CPU the split saves little per epoch and compiles
    every shape once per device (docs/decisions.md, "Throughput")."""
    local = list(jax.local_devices())
    if devices is None:
        devs = local[:1]
    elif isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise ValueError(f"devices={devices}, but this process has {len(local)} device(s) "
                             "(set XLA_FLAGS=--xla_force_host_platform_device_count=N first)")
        devs = local[:devices]
    else:
        devs = list(devices)
    if len(devs) > 1 and cfg.train.batching != "iid":
        raise ValueError("training on several devices needs train.batching = 'iid' "
                         f"(got {cfg.train.batching!r})")
    return devs


def gather(data: DeviceSplit, idx, n_pad: int):
    """``(pos, rel [B, 20, n_pad, 2], mask [B, n_pad])`` for windows ``idx`` (``-1``: empty)."""
    valid = idx >= 0
    safe = jnp.where(valid, idx, 0)
    pos = data.pos[safe, :, :n_pad]
    rel = data.rel[safe, :, :n_pad]
    mask = data.mask[safe, :n_pad] * valid[:, None].astype(data.mask.dtype)
    return pos, rel, mask


def epoch_plan(split: Split, cfg: Config, epoch: int):
    """The epoch's updates: ``[(idx, n_pad)]`` or, for ``batching = "iid"``, ``[IIDStep]``."""
    t = cfg.train
    if t.batching == "iid":
        return iid_plan(split, t.batch_size, cfg.data.buckets, t.data_seed, epoch,
                        t.micro_nodes, cfg.model.bn_momentum)
    return train_plan(split, t.batch_size, cfg.data.buckets, t.data_seed, epoch, t.batching)


def steps_per_epoch(split: Split, cfg: Config) -> int:
    return len(epoch_plan(split, cfg, 0))


def make_optimizer(cfg: Config, steps: int) -> optax.GradientTransformation:
    """Plain SGD (no momentum), ``lr`` then ``lr * lr_decay`` from epoch ``lr_decay_epoch``."""
    t = cfg.train
    sched = optax.piecewise_constant_schedule(t.lr, {t.lr_decay_epoch * steps: t.lr_decay})
    return optax.sgd(sched)


def lr_at_epoch(cfg: Config, epoch: int) -> float:
    t = cfg.train
    return t.lr * (t.lr_decay if epoch >= t.lr_decay_epoch else 1.0)


def seed_keys(seed: int):
    """``(init_key, loss_root)`` for a seed."""
    k = jax.random.split(jax.random.PRNGKey(seed))
    return k[0], k[1]


def init_state(cfg: Config, steps_per_epoch: int, seed: int | None = None) -> dict:
    seed = cfg.train.seed if seed is None else seed
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    v = init_variables(model, seed_keys(seed)[0], obs_len=cfg.data.obs_len)
    tx = make_optimizer(cfg, steps_per_epoch)
    return {"params": v["params"], "batch_stats": v["batch_stats"],
            "opt_state": tx.init(v["params"]), "step": jnp.zeros((), jnp.int32)}


def make_step(cfg: Config, tx: optax.GradientTransformation, mmd: bool = True):
    """Pure ``step(state, data, idx, alpha, loss_root, n_pad) -> (state, (loss, nll, mmd))``.

    ``mmd=False`` (a solo run with ``alpha = 0``) leaves the MMD term out of the program: the
    same loss and gradient, without its cost; its metric is then NaN (logged as null).
    """
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def step(state, data, idx, alpha, loss_root, n_pad):
        pos, rel, mask = gather(data, idx, n_pad)
        key = jax.random.fold_in(loss_root, state["step"])
        pos, rel = augment(key, pos, rel, cfg.train.augment_rotate, cfg.train.augment_speed)

        def loss_fn(params):
            out, upd = model.apply({"params": params, "batch_stats": state["batch_stats"]},
                                   rel[:, :obs_len], mask, train=True, mutable=["batch_stats"],
                                   obs_pos=pos[:, :obs_len])
            if not mmd:
                nll = nll_loss(out, rel[:, obs_len:], mask)
                return nll, (upd["batch_stats"], nll, jnp.float32(jnp.nan))
            loss, (nll, mm) = total_loss(key, out, rel[:, obs_len:], mask, alpha,
                                         cfg.train.mmd_max, cfg.train.mmd_form)
            return loss, (upd["batch_stats"], nll, mm)

        (loss, (bs, nll, mm)), g = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        updates, opt = tx.update(g, state["opt_state"], state["params"])
        new = {"params": optax.apply_updates(state["params"], updates), "batch_stats": bs,
               "opt_state": opt, "step": state["step"] + 1}
        return new, jnp.stack([loss, nll, mm])

    return step


def make_micro(cfg: Config, tx: optax.GradientTransformation, mmd: bool = True):
    """The two pure halves of an ``iid`` update.

    ``chunk(acc, state, data, idx, ema_w, alpha, loss_root, ci, n_pad) -> acc``: adds one
    micro-batch's gradient of ``sum_w NLL_w + alpha * n_real * MMD`` (sums, not means), its
    metrics and its running-statistics contributions to ``acc``.
    ``update(state, acc, keep, n_real) -> (state, (loss, nll, mmd))``: the SGD step with the
    batch-mean gradient ``acc / n_real`` and ``running = keep * running + contributions``.
    The sum over micro-batches of the window sums is the padded batch's gradient (up to
    rounding); the MMD term is estimated per micro-batch and weighted by its windows
    (``mmd=False``: left out, as in ``make_step``).
    """
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def chunk(acc, state, data, idx, ema_w, alpha, loss_root, ci, n_pad):
        pos, rel, mask = gather(data, idx, n_pad)
        key = jax.random.fold_in(jax.random.fold_in(loss_root, state["step"]), ci)
        pos, rel = augment(key, pos, rel, cfg.train.augment_rotate, cfg.train.augment_speed)
        real = jnp.sum((jnp.sum(mask, axis=-1) > 0).astype(jnp.float32))

        def loss_fn(params):
            out, upd = model.apply({"params": params, "batch_stats": state["batch_stats"]},
                                   rel[:, :obs_len], mask, train=True, mutable=["batch_stats"],
                                   bn_weights=ema_w, obs_pos=pos[:, :obs_len])
            nll = jnp.sum(nll_per_window(out, rel[:, obs_len:], mask))
            if not mmd:
                return nll, (upd["batch_stats"], nll, jnp.float32(jnp.nan))
            mm = mmd_loss(key, out, rel[:, obs_len:], mask, cfg.train.mmd_max,
                          cfg.train.mmd_form) * real
            return nll + alpha * mm, (upd["batch_stats"], nll, mm)

        (loss, (bs, nll, mm)), g = jax.value_and_grad(loss_fn, has_aux=True)(state["params"])
        new = {"g": g, "bs": bs, "m": jnp.stack([loss, nll, mm])}
        return jax.tree_util.tree_map(jnp.add, acc, new)

    def update(state, acc, keep, n_real):
        g = jax.tree_util.tree_map(lambda x: x / n_real, acc["g"])
        updates, opt = tx.update(g, state["opt_state"], state["params"])
        bs = jax.tree_util.tree_map(lambda old, c: keep * old + c, state["batch_stats"],
                                    acc["bs"])
        new = {"params": optax.apply_updates(state["params"], updates), "batch_stats": bs,
               "opt_state": opt, "step": state["step"] + 1}
        return new, acc["m"] / n_real

    def zeros(state):
        z = lambda t: jax.tree_util.tree_map(jnp.zeros_like, t)
        return {"g": z(state["params"]), "bs": z(state["batch_stats"]),
                "m": jnp.zeros(jnp.shape(state["step"]) + (3,), jnp.float32)}

    return chunk, update, zeros


def make_population_stats(cfg: Config):
    """Pure ``stats(variables, data, idx, weights, n_pad) -> batch_stats contributions``:
    ``sum_i weights[i] * (per-window mean, unbiased variance)`` of every BatchNorm layer,
    in training mode. With ``weights = 1/K`` over K windows: their average statistics."""
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def stats(variables, data, idx, weights, n_pad):
        pos, rel, mask = gather(data, idx, n_pad)
        _, upd = model.apply(variables, rel[:, :obs_len], mask, train=True,
                             mutable=["batch_stats"], bn_weights=weights,
                             obs_pos=pos[:, :obs_len])
        return upd["batch_stats"]

    return stats


def make_val(cfg: Config):
    """Pure ``val(variables, data, idx, n_pad) -> sum over real windows of the window NLL``."""
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    obs_len = cfg.data.obs_len

    def val(variables, data, idx, n_pad):
        pos, rel, mask = gather(data, idx, n_pad)
        out = model.apply(variables, rel[:, :obs_len], mask, train=False,
                          obs_pos=pos[:, :obs_len])
        return jnp.sum(nll_per_window(out, rel[:, obs_len:], mask))

    return val


class Compiled:
    """jit (optionally vmapped over members) versions of step and val, one per ``n_pad``.

    ``iid_step`` with ``data`` a tuple of per-device splits (``replicate``) is data parallel:
    the step's micro-batches are dealt to the devices (balanced by padded slots), each device
    sums its share's gradient and statistics contributions, and device 0 adds them and
    updates. The sum is the same as on one device up to float32 rounding (tested); the
    devices run concurrently because dispatch is asynchronous.
    """

    def __init__(self, cfg: Config, tx, members: bool = False):
        mmd = members or cfg.train.alpha != 0  # a sweep's alpha is traced: always computed
        step, val = make_step(cfg, tx, mmd), make_val(cfg)
        chunk, update, zeros = make_micro(cfg, tx, mmd)
        stats = make_population_stats(cfg)
        if members:
            step = jax.vmap(step, in_axes=(0, None, None, 0, 0, None))
            val = jax.vmap(val, in_axes=(0, None, None, None))
            chunk = jax.vmap(chunk, in_axes=(0, 0, None, None, None, 0, 0, None, None))
            update = jax.vmap(update, in_axes=(0, 0, None, None))
            zeros = jax.vmap(zeros)
            stats = jax.vmap(stats, in_axes=(0, None, None, None, None))
        self._step = jax.jit(step, static_argnums=5, donate_argnums=0)
        self._val = jax.jit(val, static_argnums=3)
        self._chunk = jax.jit(chunk, static_argnums=8, donate_argnums=0)
        self._update = jax.jit(update, donate_argnums=0)
        self._zeros = jax.jit(zeros)
        self._stats = jax.jit(stats, static_argnums=4)
        self._add = jax.jit(lambda a, b: jax.tree_util.tree_map(jnp.add, a, b),
                            donate_argnums=0)
        self._consts: dict = {}

    def step(self, state, data, idx, alpha, loss_root, n_pad):
        return self._step(state, data, idx, alpha, loss_root, n_pad)

    def val(self, variables, data, idx, n_pad):
        return self._val(variables, data, idx, n_pad)

    def _on(self, devices, alpha, loss_root):
        """``alpha`` and ``loss_root`` placed on each device (cached: they rarely change)."""
        key = tuple(d.id for d in devices)
        hit = self._consts.get(key)
        if hit is None or hit[0] is not alpha or hit[1] is not loss_root:
            hit = (alpha, loss_root, [(jax.device_put(alpha, d), jax.device_put(loss_root, d))
                                      for d in devices])
            self._consts[key] = hit
        return hit[2]

    def _iid_step_parallel(self, state, data, plan_step, alpha, loss_root):
        devs = [next(iter(d.pos.devices())) for d in data]
        consts = self._on(devs, alpha, loss_root)
        rep = {k: state[k] for k in ("params", "batch_stats", "step")}
        reps = [state] + [jax.device_put(rep, d) for d in devs[1:]]
        accs = [self._zeros(r) for r in reps]
        load = [0] * len(devs)
        for ci, (idx, n_pad, w) in enumerate(plan_step.chunks):
            k = load.index(min(load))
            load[k] += len(idx) * n_pad
            d = devs[k]
            accs[k] = self._chunk(accs[k], reps[k], data[k],
                                  jax.device_put(np.asarray(idx, np.int32), d),
                                  jax.device_put(np.asarray(w, np.float32), d), consts[k][0],
                                  consts[k][1], jax.device_put(np.int32(ci), d), n_pad)
        acc = accs[0]
        for k in range(1, len(devs)):
            acc = self._add(acc, jax.device_put(accs[k], devs[0]))
        return self._update(state, acc, jnp.float32(plan_step.keep),
                            jnp.float32(plan_step.n_real))

    def iid_step(self, state, data, plan_step, alpha, loss_root):
        if isinstance(data, tuple) and not isinstance(data, DeviceSplit):
            if len(data) > 1:
                return self._iid_step_parallel(state, data, plan_step, alpha, loss_root)
            data = data[0]
        acc = self._zeros(state)
        for ci, (idx, n_pad, w) in enumerate(plan_step.chunks):
            # numpy operands, not jnp ones: jnp.asarray/jnp.float32 of host values run eager
            # conversions that wait for the queued steps (a third of an epoch in cProfile).
            acc = self._chunk(acc, state, data, np.asarray(idx, np.int32),
                              np.asarray(w, np.float32), alpha, loss_root, np.int32(ci), n_pad)
        return self._update(state, acc, np.float32(plan_step.keep), np.float32(plan_step.n_real))

    def population_stats(self, variables, data, plan):
        """Average per-window statistics over the windows of ``plan`` (``[(idx, n_pad)]``)."""
        total = None
        k = sum(int((np.asarray(idx) >= 0).sum()) for idx, _ in plan)
        for idx, n_pad in plan:
            idx = np.asarray(idx)
            w = jnp.asarray((idx >= 0) / k, jnp.float32)
            c = self._stats(variables, data, jnp.asarray(idx, jnp.int32), w, n_pad)
            total = c if total is None else jax.tree_util.tree_map(jnp.add, total, c)
        return total


def load_data(cfg: Config, data_root=None):
    train = load_split(cfg.scene, "train", cfg.data, data_root)
    if cfg.train.max_train_windows and cfg.train.max_train_windows < train.num_windows:
        rng = np.random.default_rng(cfg.train.data_seed)
        keep = np.sort(rng.choice(train.num_windows, cfg.train.max_train_windows, replace=False))
        train = train.subset(keep)
    val = load_split(cfg.scene, "val", cfg.data, data_root)
    if cfg.train.max_train_windows:  # smoke runs: a matching slice of validation
        k = max(1, min(val.num_windows, cfg.train.max_train_windows // 4))
        val = val.subset(np.arange(k))
    return train, val


def run_epoch(comp: Compiled, state, train: Split, dtrain: DeviceSplit, cfg: Config, epoch,
              alpha, loss_root):
    """One epoch of updates; returns ``(state, losses [steps, (members,) 3])`` (on device)."""
    losses = []
    for item in epoch_plan(train, cfg, epoch):
        if cfg.train.batching == "iid":
            state, m = comp.iid_step(state, dtrain, item, alpha, loss_root)
        else:
            idx, n_pad = item
            state, m = comp.step(state, dtrain, jnp.asarray(idx, jnp.int32), alpha, loss_root,
                                 n_pad)
        losses.append(m)
    return state, jnp.stack(losses)


def bn_eval_plan(train: Split, cfg: Config):
    """The fixed training windows whose average statistics ``train.bn_eval = "recompute"``
    uses: ``train.bn_eval_windows`` of them, drawn once from ``train.data_seed``."""
    k = min(cfg.train.bn_eval_windows, train.num_windows)
    rng = np.random.default_rng([cfg.train.data_seed, 7919])
    idx = np.sort(rng.choice(train.num_windows, k, replace=False))
    sub = train.subset(idx)
    return [(np.where(i >= 0, idx[np.maximum(i, 0)], -1), n)
            for i, n in eval_plan(sub, cfg.data.buckets, nodes_per_batch=4096)]


def eval_batch_stats(comp: Compiled, state, dtrain: DeviceSplit, plan, cfg: Config):
    """The statistics validation and the saved checkpoints use (``train.bn_eval``)."""
    if cfg.train.bn_eval == "running":
        return state["batch_stats"]
    variables = {"params": state["params"], "batch_stats": state["batch_stats"]}
    return comp.population_stats(variables, dtrain, plan)


def validate(comp: Compiled, variables, val: Split, dval: DeviceSplit, cfg: Config):
    tot = 0.0
    for idx, n_pad in eval_plan(val, cfg.data.buckets, nodes_per_batch=4096):
        tot = tot + comp.val(variables, dval, jnp.asarray(idx, jnp.int32), n_pad)
    return tot / val.num_windows


def check_finite(losses: np.ndarray, epoch: int, steps: int, what: str = "",
                 kept: str = "the checkpoints of the last good epoch are kept") -> None:
    bad = ~np.isfinite(losses)
    if bad.any():
        j = int(np.argwhere(bad)[0][0])
        raise TrainingDiverged(
            f"{what}non-finite loss ({losses[j].ravel()[0]}) at epoch {epoch}, step {j} "
            f"(global step {epoch * steps + j}); training stopped, {kept}"
        )


def _kept(run: RunDir) -> str:
    e = run.latest_epoch("latest")
    if e is None:
        return "no checkpoint had been written yet"
    return f"the checkpoints of the last good epoch ({e}) are kept in {run.path}/ckpt"


def _finite_or_none(x: np.ndarray):
    m = float(np.mean(x))
    return m if math.isfinite(m) else None  # null: not computed (alpha = 0)


def history_row(cfg: Config, epoch: int, losses: np.ndarray, val_loss: float, windows: int,
                train_s: float, epoch_s: float, best: bool) -> dict:
    """One ``metrics.jsonl`` line; ``losses [steps, 3]`` holds (loss, nll, mmd) per step."""
    return {"epoch": epoch, "train_loss": float(losses[:, 0].mean()),
            "train_nll": float(losses[:, 1].mean()), "train_mmd": _finite_or_none(losses[:, 2]),
            "val_loss": val_loss, "lr": lr_at_epoch(cfg, epoch),
            "windows_per_s": windows / train_s, "epoch_s": epoch_s, "best": best}


class Progress:
    """A one-line progress bar on a terminal, one line per ``every`` epochs otherwise."""

    def __init__(self, total: int, enabled: bool = True, every: int = 10):
        self.total, self.enabled, self.every = total, enabled, every
        self.tty = sys.stderr.isatty()

    def update(self, row: dict) -> None:
        if not self.enabled:
            return
        e = row["epoch"] + 1
        done = int(30 * e / self.total)
        msg = (f"[{'#' * done}{'.' * (30 - done)}] epoch {e}/{self.total} "
               f"loss {row['train_loss']:.4f} val {row['val_loss']:.4f} lr {row['lr']:g} "
               f"{row['windows_per_s']:.0f} win/s")
        if self.tty:
            print("\r" + msg, end="\n" if e == self.total else "", file=sys.stderr, flush=True)
        elif e % self.every == 0 or e == self.total or e == 1:
            print(msg, file=sys.stderr, flush=True)


def train(cfg: Config, workdir, resume: bool = False, data_root=None, progress: bool = True,
          stop_after: int | None = None, devices=None, resume_from: str = "latest",
          _fault=None, report=None) -> dict:
    """Train ``cfg`` into ``workdir``; returns ``{"history", "best_epoch", "best_val", ...}``.

    ``resume``: continue from the latest checkpoint. Without it, a folder that already holds
    checkpoints is refused. ``stop_after``: stop (as if interrupted) after that many epochs
    of this call. ``devices``: see ``train_devices`` (default one; several give the same
    result up to float32 rounding). ``resume_from``: ``"latest"`` or ``"best"`` (when the
    latest checkpoint is damaged). The folder is locked for the duration (``RunDir.lock``).
    ``report(line)``: called with the one-line data summary of the train and validation
    splits and each data warning (``kagt_jax.data_report``).
    """
    from .config import validate

    validate(cfg)  # before anything is written
    run = RunDir(workdir)
    run.lock()
    try:
        return _train(cfg, run, resume, data_root, progress, stop_after, devices, resume_from,
                      _fault, report)
    finally:
        run.close()


def resume_run(run: RunDir, like, resume_from: str = "latest"):
    """Bring an interrupted run folder to a consistent state and restore it.

    Derives everything from ``metrics.jsonl`` (an epoch is committed by its row) instead of
    trusting the order of writes: checkpoints of uncommitted epochs are deleted, the state is
    restored from the newest ``ckpt/<resume_from>`` checkpoint (verified), the history is cut
    to that epoch, and the best epoch is recomputed from it, with ``ckpt/best`` and
    ``best.json`` made to agree. Returns ``(epoch, state, history, best)``.
    """
    rows = run.read_history()
    committed = rows[-1]["epoch"] if rows else -1
    for which in ("latest", "best"):
        for e in run.epochs(which):
            if e > committed:
                run.delete(which, e)  # killed after the save, before the metrics row
    have = run.epochs(resume_from)
    if not have:
        raise CheckpointError(
            f"cannot resume {run.path}: ckpt/{resume_from} holds no checkpoint (metrics.jsonl "
            f"has {len(rows)} epoch(s)); start again with a new --workdir (or delete this one)")
    last = have[-1]
    try:
        _, state = run.restore(resume_from, like, last)
    except CheckpointError as e:
        other = "best" if resume_from == "latest" else "latest"
        hint = ""
        for alt in reversed(run.epochs(other)):
            try:
                run.verify(other, alt)
            except CheckpointError:
                continue
            hint = (f"; ckpt/{other}/{alt} is intact: continue from epoch {alt} with "
                    f"--resume --resume-from {other}")
            break
        raise CheckpointError(f"{e}{hint}") from None
    history = [h for h in rows if h["epoch"] <= last]
    best = {"epoch": -1, "val_loss": math.inf}
    for h in history:  # the training loop's rule: strictly better
        if h["val_loss"] < best["val_loss"]:
            best = {"epoch": h["epoch"], "val_loss": h["val_loss"]}
    if best["epoch"] >= 0 and best["epoch"] not in run.epochs("best"):
        if best["epoch"] != last:
            raise CheckpointError(
                f"cannot resume {run.path}: ckpt/best/{best['epoch']} (the best epoch in "
                "metrics.jsonl) is missing; start again with a new --workdir")
        run.save("best", last, state)  # the restored state is the best one
        run.wait()
    run.prune("best", [best["epoch"]])
    for e in run.epochs("latest"):
        if e > last:
            run.delete("latest", e)
    run.write_history(history)
    if best["epoch"] >= 0:
        run.write_best(best)
    elif (run.path / "best.json").is_file():
        (run.path / "best.json").unlink()
    return last, state, history, best


class _Fault(Exception):
    """Raised by the ``_fault`` hook of ``train`` (tests simulate a kill at a given point)."""


def _train(cfg, run, resume, data_root, progress, stop_after, devices, resume_from, _fault,
           report=None):
    fault = _fault or (lambda point, epoch: None)
    train_s, val_s = load_data(cfg, data_root)
    if report is not None:
        from .data_report import summary_line

        for s in (train_s, val_s):
            if s.report:
                report(summary_line(s.report))
                for w in s.report["warnings"]:
                    report(f"warning: {w}")
    spe = steps_per_epoch(train_s, cfg)
    tx = make_optimizer(cfg, spe)
    state = init_state(cfg, spe)
    start, history, best = 0, [], {"epoch": -1, "val_loss": math.inf}
    started = (run.path / "config.json").is_file() and (
        run.read_history() or run.epochs("latest") or run.epochs("best"))
    if started or (resume and (run.path / "config.json").is_file()):
        if not resume:
            raise FileExistsError(f"{run.path} already holds a run; pass --resume to continue "
                                  "it or choose another --workdir")
        saved = run.read_config()
        if saved.to_dict() != cfg.to_dict():
            diff = [f"{sec}.{k}" for sec in ("data", "model", "train")
                    for k, v in saved.to_dict()[sec].items() if cfg.to_dict()[sec][k] != v]
            if saved.scene != cfg.scene:
                diff.insert(0, "scene")
            raise ValueError(f"{run.path}: --resume with a config that differs from the run's "
                             f"config.json ({', '.join(diff)})")
        if not run.read_history() and not run.epochs(resume_from):
            pass  # nothing was committed: start from the beginning in the same folder
        else:
            last, state, history, best = resume_run(run, state, resume_from)
            start = last + 1
    elif resume:
        raise CheckpointError(f"cannot resume {run.path}: it holds no run (no config.json); "
                              "drop --resume to start one")
    else:
        run.write_config(cfg)
        run.write_history([])
    comp = Compiled(cfg, tx)
    devs = train_devices(cfg, devices)
    if len(devs) > 1:
        dtrain_all = replicate(train_s, cfg.data.buckets, devs)
        dtrain = dtrain_all[0]
    else:
        dtrain = dtrain_all = to_device(train_s, cfg.data.buckets)
    dval = to_device(val_s, cfg.data.buckets)
    loss_root = seed_keys(cfg.train.seed)[1]
    alpha = jnp.asarray(cfg.train.alpha, jnp.float32)
    recompute = cfg.train.bn_eval == "recompute" or cfg.train.also_recompute
    stats_plan = bn_eval_plan(train_s, cfg) if recompute else None
    also = cfg.train.also_recompute and cfg.train.bn_eval == "running"
    best_re = min((h["val_loss_recompute"] for h in history if "val_loss_recompute" in h),
                  default=math.inf)
    bar = Progress(cfg.train.epochs, progress)
    t_run = time.perf_counter()
    end = cfg.train.epochs if stop_after is None else min(cfg.train.epochs, start + stop_after)
    for epoch in range(start, end):
        t0 = time.perf_counter()
        state, losses = run_epoch(comp, state, train_s, dtrain_all, cfg, epoch, alpha,
                                  loss_root)
        losses = np.asarray(losses)
        t1 = time.perf_counter()
        check_finite(losses[:, 0], epoch, spe, kept=_kept(run))
        # "recompute": the running averages are replaced by the average statistics of a
        # fixed set of training windows (training itself never reads them).
        state["batch_stats"] = eval_batch_stats(comp, state, dtrain, stats_plan, cfg)
        variables = {"params": state["params"], "batch_stats": state["batch_stats"]}
        val_loss = float(validate(comp, variables, val_s, dval, cfg))
        if not math.isfinite(val_loss):
            raise TrainingDiverged(f"non-finite validation loss at epoch {epoch}; training "
                                   f"stopped, {_kept(run)}")
        improved = val_loss < best["val_loss"]
        if also:
            v_re = {"params": state["params"],
                    "batch_stats": comp.population_stats(variables, dtrain, stats_plan)}
            val_re = float(validate(comp, v_re, val_s, dval, cfg))
            if val_re < best_re:
                best_re = val_re
                save_variables_npz(run.path / "best_recompute.npz", v_re)
        row = history_row(cfg, epoch, losses, val_loss, train_s.num_windows, t1 - t0,
                          time.perf_counter() - t0, improved)
        if also:
            row["val_loss_recompute"] = val_re
        # The epoch's writes, in an order whose every prefix resume_run can repair:
        # checkpoints (the latest one also whenever the best improves, so the best epoch
        # is never newer than the latest checkpoint), checksums, best.json, then the
        # metrics row that commits the epoch, then pruning of older checkpoints.
        if improved:
            best = {"epoch": epoch, "val_loss": val_loss}
            run.save("best", epoch, state)
        fault("saved_best", epoch)
        due = (epoch + 1) % cfg.train.checkpoint_every == 0 or epoch + 1 == end
        if due or improved:
            run.save("latest", epoch, state)
        fault("saved_latest", epoch)
        run.wait()  # best.json must never point at an unfinished checkpoint
        fault("checksums", epoch)
        if improved:
            run.write_best(best)
        fault("best_json", epoch)
        run.append_history(row)
        fault("metrics_row", epoch)
        run.prune("best", [best["epoch"]])
        if due or improved:
            run.prune("latest", [epoch])
        history.append(row)
        bar.update(row)
    return {"history": history, "best_epoch": best["epoch"], "best_val": best["val_loss"],
            "workdir": str(run.path), "wall_s": time.perf_counter() - t_run,
            "devices": len(devs),
            "state": state}


def default_workdir(cfg: Config) -> str:
    return f"runs/{cfg.scene}-{cfg.model.variant}-a{cfg.train.alpha:g}-s{cfg.train.seed}"
