"""The four reference SGD steps of ``reference_train_steps.npz``, one step at a time, by the
trainer's own step (``make_step``; its gradient read back with ``keep_gradient``).

Shared by ``tests/lib/test_parity.py`` (which asserts the tolerances) and
``scripts/isa_spread.py`` (which measures how far each quantity moves between instruction
sets, the measurement those tolerances come from).

Each step ``s`` starts from the fixture's own state (``init/*`` for step 0, the reference's
``step{s-1}/after/*`` for the others), so a step is compared alone: chaining our own states
lets float32 rounding of one step grow through the next ones (SGD amplifies it; on an AVX2
CPU a chained step 2 moved a gradient by 4e-4, 1.4% of the leaf, while every single step
stays within a few 1e-6).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import optax

from kagt_jax.config import Config
from kagt_jax.model.losses import nll_per_window
from kagt_jax.model.network import TrajectoryModel
from kagt_jax.model.weights import default_weights_dir, import_social_stgcnn
from kagt_jax.training.loop import DeviceSplit, TrainState, make_optimizer, make_step

FIXTURE = default_weights_dir() / "reference_train_steps.npz"
# The one ill-conditioned leaf: the first BatchNorm's bias (``st_gcns.0.tcn.0.bias``). In
# two-pedestrian windows its gradient is dominated by rounding (the fixture's README).
SOFT = "['tcn_bn1']['bias']"


def load_fixture():
    with np.load(FIXTURE) as z:
        arrays = {k: z[k] for k in z.files}
    counts = arrays["windows/counts"]
    flat = arrays["windows/pos_flat"]
    W, n_pad = len(counts), 16
    pos = np.zeros((W, 20, n_pad, 2), np.float32)
    mask = np.zeros((W, n_pad), np.float32)
    start = np.concatenate([[0], np.cumsum(counts)])
    for w in range(W):
        pos[w, :, : counts[w]] = flat[start[w] : start[w + 1]].transpose(1, 0, 2)
        mask[w, : counts[w]] = 1.0
    rel = np.zeros_like(pos)
    rel[:, 1:] = pos[:, 1:] - pos[:, :-1]
    return arrays, DeviceSplit(jnp.asarray(pos), jnp.asarray(rel), jnp.asarray(mask))


def _state(arrays, prefix):
    sub = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    return import_social_stgcnn(sub, prefix)


def flat(tree):
    return {jax.tree_util.keystr(p): np.asarray(x)
            for p, x in jax.tree_util.tree_leaves_with_path(tree)}


def _grads(arrays, s):
    """The fixture's gradient of step ``s`` as a Flax ``params`` tree."""
    g = {k[len(f"step{s}/grad/"):]: v for k, v in arrays.items()
         if k.startswith(f"step{s}/grad/")}
    # The importer wants the running statistics too; they are not compared here.
    g.update({k[len("init/"):]: v for k, v in arrays.items()
              if k.startswith("init/") and ("running" in k or "num_batches" in k)})
    return import_social_stgcnn(g, f"step{s}/grad")["params"]


def _after(state) -> dict:
    """Flat leaves of a state's params and batch statistics, keyed ``params[...]``."""
    return {c + k: x for c in ("params", "batch_stats") for k, x in flat(state[c]).items()}


def keep_gradient() -> optax.GradientTransformation:
    """An optax transformation that passes the gradient on unchanged and keeps it as its
    state: chained before the optimiser, the step's own gradient is read back from
    ``opt_state[0]`` after the update, so no second forward and backward program is
    compiled to get it (each took 8-9 s to compile on the CPU)."""
    return optax.GradientTransformation(lambda p: jax.tree_util.tree_map(jnp.zeros_like, p),
                                        lambda g, state, params=None: (g, g))


def steps(arrays, data):
    """Yield, for each step ``s``, ``(s, ours, reference)``: dicts with ``window_nll``,
    ``loss``, ``grad`` (flat leaves), ``after`` (flat params and batch statistics) and, for
    the last step, ``eval_nll`` (eval mode on the first 64 windows after the step)."""
    cfg = Config(scene="zara2").replace(model={"variant": "base"}, train={"alpha": 0.0})
    model = TrajectoryModel(cfg.model)
    tx = optax.chain(keep_gradient(), make_optimizer(cfg, steps=1000))
    # alpha 0, as the trainer builds it for a Base run: no MMD term in the program
    step = jax.jit(make_step(cfg, mmd=False), static_argnums=5)

    # forward passes only (the gradient is the step's own, keep_gradient): train mode before
    # each step, eval mode after the last
    @functools.partial(jax.jit, static_argnames="train")
    def window_nll(variables, idx, train):
        rel, mask = data.rel[idx], data.mask[idx]
        out = model.apply(variables, rel[:, :8], mask, train=train,
                          mutable=["batch_stats"] if train else False)
        return nll_per_window(out[0] if train else out, rel[:, 8:], mask)

    opt_state = None
    for s in range(4):
        start = _state(arrays, "init/" if s == 0 else f"step{s - 1}/after/")
        if opt_state is None:  # plain SGD: the optimiser state holds only the schedule count
            opt_state = tx.init(start["params"])
        state = TrainState(step=jnp.asarray(s, jnp.int32), apply_fn=model.apply,
                           params=start["params"], tx=tx, opt_state=opt_state,
                           batch_stats=start["batch_stats"])
        idx = jnp.arange(128 * s, 128 * (s + 1), dtype=jnp.int32)
        wnll = window_nll(state.variables, idx, train=True)
        state, m = step(state, data, idx, jnp.float32(0.0), jax.random.PRNGKey(0), 16)
        opt_state = state.opt_state
        after = _state(arrays, f"step{s}/after/")
        ours = {"window_nll": np.asarray(wnll), "loss": float(m.loss),
                "grad": flat(state.opt_state[0]), "after": _after(state.variables)}
        ref = {"window_nll": arrays[f"step{s}/window_nll"], "loss": float(arrays[f"step{s}/loss"]),
               "grad": flat(_grads(arrays, s)),
               "after": _after(after)}
        if s == 3:  # eval mode with the reference's state after step 3
            v = {"params": after["params"], "batch_stats": after["batch_stats"]}
            ours["eval_nll"] = np.asarray(window_nll(v, jnp.arange(64), train=False))
            ref["eval_nll"] = arrays["eval/window_nll_first64"]
        yield s, ours, ref


def one_step_deviations() -> dict:
    """The largest absolute difference of each quantity over the four steps (``SOFT``
    apart): the NLLs, the loss, the gradients and the state after the step."""
    arrays, data = load_fixture()
    d = {k: 0.0 for k in ("window_nll", "loss", "grad_abs", "after_abs",
                          "soft_grad_abs", "soft_after_abs", "eval_nll")}
    for _, ours, ref in steps(arrays, data):
        d["window_nll"] = max(d["window_nll"],
                              float(np.max(np.abs(ours["window_nll"] - ref["window_nll"]))))
        d["loss"] = max(d["loss"], abs(ours["loss"] - ref["loss"]))
        for k, x in ours["grad"].items():
            diff = float(np.max(np.abs(x - ref["grad"][k])))
            if k == SOFT:
                d["soft_grad_abs"] = max(d["soft_grad_abs"], diff)
                continue
            d["grad_abs"] = max(d["grad_abs"], diff)
        for k, x in ours["after"].items():
            diff = float(np.max(np.abs(x - ref["after"][k])))
            key = "soft_after_abs" if k == "params" + SOFT else "after_abs"
            d[key] = max(d[key], diff)
        if "eval_nll" in ours:
            d["eval_nll"] = float(np.max(np.abs(ours["eval_nll"] - ref["eval_nll"])))
    return d
