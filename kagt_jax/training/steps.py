"""Training steps: the train state, pure step factories over device-resident data, ``StepPrograms``.

The state is a ``TrainState`` (flax's, with ``batch_stats``). Batches are drawn
from the split held on the device (``DeviceSplit``: ``pos, rel [W, 20, N_max, 2]``,
``mask [W, N_max]``) by index (``idx [B]``, ``-1`` = filler), so a step moves only ``B``
integers to the device. Everything random derives from ``(seed, step)`` and the shuffle from
``(data_seed, epoch)``, so a resumed run continues exactly as if it had never stopped.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training import train_state

from kagt_jax.config import Config, pack_widths
from kagt_jax.data import Batch, Split, bucket_size, iid_plan, train_plan
from kagt_jax.data.packing import PackedChunk
from kagt_jax.errors import UserError
from kagt_jax.model.network import forward, init_variables, model_of
from kagt_jax.model.rng import stream
from kagt_jax.runtime import auto_cpu_devices
from kagt_jax.training.augment import augment
from kagt_jax.training.objective import objective, window_nll_sum
from kagt_jax.training.packed import make_packed_chunk
from kagt_jax.training.step_metrics import StepMetrics, stack_metrics  # noqa: F401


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
    """The devices one run trains on, between which an ``iid`` run deals its micro-batches:
    the first local device (``None``, the Python API's default), ``devices`` (an int: the
    first that many local devices; a list: those) or ``"auto"`` (``bin/train.py``'s
    default): on the CPU with ``iid`` batching, ``min(2, cores this process may use, CPU
    devices it has)``, else one.

    With ``XLA_FLAGS=--xla_force_host_platform_device_count=2``
    (``kagt_jax.runtime.set_cpu_devices``, which ``bin/train.py`` sets) the two cores of a
    machine are two CPU devices. Two devices give the one-device run up to float32 rounding
    (tested) in less epoch time, but compile every shape once per device (docs/decisions.md,
    "Two devices by default in bin/train.py", has the measurements)."""
    local = list(jax.local_devices())
    if devices is None:
        devs = local[:1]
    elif devices == "auto":
        iid_cpu = cfg.train.batching == "iid" and local[0].platform == "cpu"
        devs = local[:min(auto_cpu_devices(), len(local))] if iid_cpu else local[:1]
    elif isinstance(devices, int):
        if not 1 <= devices <= len(local):
            raise UserError(f"devices={devices}, but this process has {len(local)} device(s) "
                             "(set XLA_FLAGS=--xla_force_host_platform_device_count=N first)")
        devs = local[:devices]
    elif isinstance(devices, str):
        raise UserError(f"devices must be a count, a list of devices or 'auto' "
                         f"(got {devices!r})")
    else:
        devs = list(devices)
    if len(devs) > 1 and cfg.train.batching != "iid":
        raise UserError("training on several devices needs train.batching = 'iid' "
                         f"(got {cfg.train.batching!r})")
    return devs


def gather(data: DeviceSplit, idx, n_pad: int) -> Batch:
    """The ``Batch`` of windows ``idx`` (``-1``: empty) padded to ``n_pad``, gathered on the
    device (``data.batching.make_batch`` is its host twin): ``pos, rel [B, 20, n_pad, 2]``,
    ``mask [B, n_pad]`` (zero for empty windows), ``wmask [B]``."""
    valid = idx >= 0
    safe = jnp.where(valid, idx, 0)
    wm = valid.astype(data.mask.dtype)
    return Batch(pos=data.pos[safe, :, :n_pad], rel=data.rel[safe, :, :n_pad],
                 mask=data.mask[safe, :n_pad] * wm[:, None], wmask=wm)


def epoch_plan(split: Split, cfg: Config, epoch: int):
    """The epoch's updates: ``[(idx, n_pad)]`` or, for ``batching = "iid"``, ``[IIDStep]``."""
    t = cfg.train
    if t.batching == "iid":
        return iid_plan(split, t.batch_size, cfg.data.buckets, t.data_seed, epoch,
                        t.micro_nodes, cfg.model.bn_momentum, t.packing, pack_widths(cfg))
    return train_plan(split, t.batch_size, cfg.data.buckets, t.data_seed, epoch, t.batching)


def steps_per_epoch(split: Split, cfg: Config) -> int:
    return len(epoch_plan(split, cfg, 0))


def lr_schedule(cfg: Config, steps: int) -> optax.Schedule:
    """The learning rate by update: ``lr``, then ``lr * lr_decay`` from the first update of
    epoch ``lr_decay_epoch`` (``steps`` updates an epoch)."""
    t = cfg.train
    return optax.piecewise_constant_schedule(t.lr, {t.lr_decay_epoch * steps: t.lr_decay})


def make_optimizer(cfg: Config, steps: int) -> optax.GradientTransformation:
    """Plain SGD (no momentum) on ``lr_schedule``."""
    return optax.sgd(lr_schedule(cfg, steps))


def lr_at_epoch(cfg: Config, epoch: int) -> float:
    """The learning rate of epoch ``epoch``, read from ``lr_schedule`` (to the 7 digits its
    float32 holds: 0.002, not 0.0020000000949949026)."""
    return float(f"{float(lr_schedule(cfg, 1)(epoch)):.7g}")


def seed_keys(seed: int):
    """``(init_key, loss_root)`` for a seed: the roots of its ``init`` and ``loss`` streams
    (``kagt_jax.model.rng.stream``; typed keys)."""
    return stream(seed, "init"), stream(seed, "loss")


class TrainState(train_state.TrainState):
    """flax's ``TrainState`` with the BatchNorm running statistics: the leaves ``step`` (int32
    scalar), ``params``, ``opt_state`` and ``batch_stats``; ``apply_fn`` (the model's
    ``apply``) and ``tx`` (``make_optimizer``) are static. ``apply_gradients(grads=g,
    batch_stats=bs)`` is one SGD update."""

    batch_stats: Any

    @property
    def variables(self) -> dict:
        """``{"params", "batch_stats"}``: what the model applies."""
        return {"params": self.params, "batch_stats": self.batch_stats}


def init_state(cfg: Config, steps_per_epoch: int, seed: int | None = None,
               tx: optax.GradientTransformation | None = None) -> TrainState:
    """The initial train state of ``cfg`` (``seed``: default ``cfg.train.seed``; ``tx``:
    default ``make_optimizer(cfg, steps_per_epoch)``; states stacked for a sweep share one)."""
    seed = cfg.train.seed if seed is None else seed
    model = model_of(cfg)
    v = init_variables(model, seed_keys(seed)[0], obs_len=cfg.data.obs_len)
    tx = make_optimizer(cfg, steps_per_epoch) if tx is None else tx
    state = TrainState.create(apply_fn=model.apply, params=v["params"], tx=tx,
                              batch_stats=v["batch_stats"])
    # flax counts ``step`` from a Python 0; the checkpoints and a sweep's stacked members
    # keep it as an int32 array leaf
    return state.replace(step=jnp.zeros((), jnp.int32))


def make_step(cfg: Config, mmd: bool = True):
    """Pure ``step(state, data, idx, alpha, loss_root, n_pad) -> (state, StepMetrics)``: one
    SGD update of the ``TrainState`` (its own ``tx``, ``state.apply_gradients``).

    ``mmd=False`` (a solo run with ``alpha = 0``) leaves the MMD term out of the program: the
    same loss and gradient, without its cost; its metric is then NaN (logged as null).
    """
    obs_len = cfg.data.obs_len

    def step(state, data, idx, alpha, loss_root, n_pad):
        pos, rel, mask, _ = gather(data, idx, n_pad)
        key = jax.random.fold_in(loss_root, state.step)
        pos, rel = augment(key, pos, rel, cfg.train.augment_rotate, cfg.train.augment_speed,
                           cfg.train.augment_flip)
        loss_fn = lambda params: objective(state.apply_fn, params, state.batch_stats, pos, rel,
                                           mask, obs_len, key, alpha, cfg.train, mmd=mmd)
        (loss, (bs, nll, mm)), g = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        return state.apply_gradients(grads=g, batch_stats=bs), StepMetrics(loss, nll, mm)

    return step


def make_micro(cfg: Config, mmd: bool = True):
    """The two pure halves of an ``iid`` update.

    ``chunk(acc, state, data, idx, ema_w, alpha, loss_root, ci, n_pad) -> acc``: adds one
    micro-batch's gradient of ``sum_w NLL_w + alpha * n_real * MMD`` (sums, not means), its
    metrics and its running-statistics contributions to ``acc``.
    ``update(state, acc, keep, n_real) -> (state, StepMetrics)``: the SGD step with the
    batch-mean gradient ``acc / n_real`` and ``running = keep * running + contributions``.
    The sum over micro-batches of the window sums is the padded batch's gradient (up to
    rounding); the MMD term is estimated per micro-batch and weighted by its windows
    (``mmd=False``: left out, as in ``make_step``).
    """
    obs_len = cfg.data.obs_len

    def chunk(acc, state, data, idx, ema_w, alpha, loss_root, ci, n_pad):
        pos, rel, mask, _ = gather(data, idx, n_pad)
        key = jax.random.fold_in(jax.random.fold_in(loss_root, state.step), ci)
        pos, rel = augment(key, pos, rel, cfg.train.augment_rotate, cfg.train.augment_speed,
                           cfg.train.augment_flip)
        real = jnp.sum((jnp.sum(mask, axis=-1) > 0).astype(jnp.float32))
        loss_fn = lambda params: objective(
            state.apply_fn, params, state.batch_stats, pos, rel, mask, obs_len, key, alpha,
            cfg.train, mmd=mmd, reduce="sum", real=real, bn_weights=ema_w)
        (loss, (bs, nll, mm)), g = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
        new = {"grad": g, "batch_stats": bs, "metrics": StepMetrics(loss, nll, mm)}
        return jax.tree_util.tree_map(jnp.add, acc, new)

    def update(state, acc, keep, n_real):
        g = jax.tree_util.tree_map(lambda x: x / n_real, acc["grad"])
        bs = jax.tree_util.tree_map(lambda old, c: keep * old + c, state.batch_stats,
                                    acc["batch_stats"])
        return (state.apply_gradients(grads=g, batch_stats=bs),
                jax.tree_util.tree_map(lambda m: m / n_real, acc["metrics"]))

    def zeros(state):
        z = lambda t: jax.tree_util.tree_map(jnp.zeros_like, t)
        return {"grad": z(state.params), "batch_stats": z(state.batch_stats),
                "metrics": StepMetrics(*(jnp.zeros(jnp.shape(state.step), jnp.float32)
                                         for _ in StepMetrics._fields))}

    return chunk, update, zeros


def member_conv(mode: str = "auto") -> str:
    """The TXP-CNN's form (``TrajectoryModel.conv``) for a sweep's vmapped members:
    ``"auto"`` is ``"matmul"`` on the CPU, where vmapped convolutions run as loops of small
    ones (docs/decisions.md, "The vmapped sweep on the CPU"), else ``"conv"`` (not measured
    on an accelerator: the solo form kept)."""
    if mode == "auto":
        return "matmul" if jax.default_backend() == "cpu" else "conv"
    return mode


def make_population_stats(cfg: Config, conv: str = "conv"):
    """Pure ``stats(variables, data, idx, weights, n_pad) -> batch_stats contributions``:
    ``sum_i weights[i] * (per-window mean, unbiased variance)`` of every BatchNorm layer,
    in training mode. With ``weights = 1/K`` over K windows: their average statistics."""
    apply_fn, obs_len = model_of(cfg, conv=conv).apply, cfg.data.obs_len

    def stats(variables, data, idx, weights, n_pad):
        pos, rel, mask, _ = gather(data, idx, n_pad)
        _, upd = forward(apply_fn, variables, pos, rel, mask, obs_len, train=True,
                         mutable=["batch_stats"], bn_weights=weights)
        return upd["batch_stats"]

    return stats


def make_val(cfg: Config, conv: str = "conv"):
    """Pure ``val(variables, data, idx, n_pad) -> sum over real windows of the window NLL``."""
    apply_fn, obs_len = model_of(cfg, conv=conv).apply, cfg.data.obs_len

    def val(variables, data, idx, n_pad):
        pos, rel, mask, _ = gather(data, idx, n_pad)
        out = forward(apply_fn, variables, pos, rel, mask, obs_len)
        return window_nll_sum(out, rel[:, obs_len:], mask)

    return val


class StepPrograms:
    """jit (optionally vmapped over members) versions of step and val, one per ``n_pad``.

    ``iid_step`` with ``data`` a tuple of per-device splits (``replicate``) is data parallel:
    the step's micro-batches are dealt to the devices (balanced by padded slots), each device
    sums its share's gradient and statistics contributions, and device 0 adds them and
    updates. The sum is the same as on one device up to float32 rounding (tested); the
    devices run concurrently because dispatch is asynchronous.
    """

    def __init__(self, cfg: Config, members: bool = False, conv: str = "conv"):
        # ``conv``: the TXP-CNN's form in validation and the statistics (the updates run the
        # states' own apply_fn: ``sweep.stack_members`` builds it with the same form)
        mmd = members or cfg.train.alpha != 0  # a sweep's alpha is traced: always computed
        step, val = make_step(cfg, mmd), make_val(cfg, conv)
        chunk, update, zeros = make_micro(cfg, mmd)
        stats = make_population_stats(cfg, conv)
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
        if cfg.train.packing == "rows":
            pchunk = make_packed_chunk(cfg, mmd)
            if members:
                pchunk = jax.vmap(pchunk, in_axes=(0, 0, None, None, 0, 0, None))
            self._pchunk = jax.jit(pchunk, donate_argnums=0)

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

    def _packed_step(self, state, data, plan_step, alpha, loss_root):
        """A packed update: one call per micro-batch, then the SGD step. (One call for the
        whole update, ``training.packed.make_packed_update``, measured slower on the CPU:
        ``bench/fused_update.py``.)"""
        acc = self._zeros(state)
        for ci, ch in enumerate(plan_step.chunks):
            acc = self._pchunk(acc, state, data, ch, alpha, loss_root, np.int32(ci))
        return self._update(state, acc, np.float32(plan_step.keep), np.float32(plan_step.n_real))

    def _iid_step_parallel(self, state, data, plan_step, alpha, loss_root):
        devs = [next(iter(d.pos.devices())) for d in data]
        consts = self._on(devs, alpha, loss_root)
        # Every operand committed to its device: a call with an uncommitted operand (the
        # state, or the zeros made from it, which jit leaves uncommitted) compiles apart from
        # the calls after it, whose accumulator is a committed output (two programs per shape
        # and device instead of one).
        reps = [jax.device_put(state, d) for d in devs]
        accs = [jax.device_put(self._zeros(r), d) for r, d in zip(reps, devs, strict=True)]
        load = [0] * len(devs)
        for ci, ch in enumerate(plan_step.chunks):
            k = load.index(min(load))
            d = devs[k]
            put = lambda a, d=d: jax.device_put(a, d)
            if isinstance(ch, PackedChunk):
                load[k] += ch.slot_w.size
                accs[k] = self._pchunk(accs[k], reps[k], data[k], type(ch)(*map(put, ch)),
                                       consts[k][0], consts[k][1], put(np.int32(ci)))
                continue
            idx, n_pad, w = ch
            load[k] += len(idx) * n_pad
            accs[k] = self._chunk(accs[k], reps[k], data[k], put(np.asarray(idx, np.int32)),
                                  put(np.asarray(w, np.float32)), consts[k][0], consts[k][1],
                                  put(np.int32(ci)), n_pad)
        acc = accs[0]
        for k in range(1, len(devs)):
            acc = self._add(acc, jax.device_put(accs[k], devs[0]))
        return self._update(state, acc, np.float32(plan_step.keep), np.float32(plan_step.n_real))

    def iid_step(self, state, data, plan_step, alpha, loss_root):
        if isinstance(data, DeviceSplit):
            data = (data,)
        if len(data) > 1 or getattr(data[0].pos, "committed", False):
            # Several devices, or data placed on one (``to_device(split, buckets, device)``):
            # every operand committed to its device. A committed split with the one-device
            # loop's uncommitted state compiled each chunk program twice (the first
            # accumulator uncommitted, the later ones not); this way a device's programs are
            # the same whether it trains alone or beside others.
            return self._iid_step_parallel(state, data, plan_step, alpha, loss_root)
        data = data[0]
        if plan_step.chunks and isinstance(plan_step.chunks[0], PackedChunk):
            return self._packed_step(state, data, plan_step, alpha, loss_root)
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
