"""Training parity with the reference code: four SGD steps of ``reference_train_steps.npz``.

The fixture (see ``shared/reference/social_stgcnn/README.md``) holds the initial state of the
reference model, the first 512 windows of ``crowds_zara02_train.txt``, and, for each of four
steps of 128 windows (mean loss, lr 0.01, plain SGD), the loss, the per-window NLL, every
gradient and the state after the step. From ``init/*`` the project's own training step, fed
the same windows in the same order, must land on all of them up to float32 rounding.

Tolerances: losses to 2e-6 absolute (float32 of a ~2.0 mean), per-window NLL to 2e-5,
gradients to 2e-4 absolute and parameters / running statistics to 5e-5 after each step
(largest differences seen: 2e-5 on parameters, 1.1e-5 on the running statistics). The one
ill-conditioned leaf is the first BatchNorm's bias (``st_gcns.0.tcn.0.bias``, our
``tcn_bn1/bias``): in two-pedestrian windows its gradient is dominated by rounding (the
fixture's README), so its gradient is compared to 5e-3 and its value to 1e-4.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import Config
from kagt_jax.model.losses import nll_per_window
from kagt_jax.model.network import TrajectoryModel
from kagt_jax.model.weights import default_weights_dir, import_social_stgcnn
from kagt_jax.training.loop import DeviceSplit, make_optimizer, make_step

FIXTURE = default_weights_dir() / "reference_train_steps.npz"
SOFT = "['tcn_bn1']['bias']"

pytestmark = pytest.mark.skipif(not Path(FIXTURE).is_file(), reason=f"no {FIXTURE}")


@pytest.fixture(scope="module")
def fixture():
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


def _flat(tree):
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


def test_four_reference_sgd_steps(fixture):
    arrays, data = fixture
    cfg = Config(scene="zara2").replace(model={"variant": "base"}, train={"alpha": 0.0})
    model = TrajectoryModel(cfg.model)
    tx = make_optimizer(cfg, steps=1000)
    init = _state(arrays, "init/")
    state = {"params": init["params"], "batch_stats": init["batch_stats"],
             "opt_state": tx.init(init["params"]), "step": jnp.zeros((), jnp.int32)}
    step = jax.jit(make_step(cfg, tx), static_argnums=5)

    @jax.jit
    def grad_and_nll(variables, idx):
        rel, mask = data.rel[idx], data.mask[idx]

        def loss(p):
            out, _ = model.apply({"params": p, "batch_stats": variables["batch_stats"]},
                                 rel[:, :8], mask, train=True, mutable=["batch_stats"])
            w = nll_per_window(out, rel[:, 8:], mask)
            return jnp.mean(w), w

        return jax.grad(loss, has_aux=True)(variables["params"])

    for s in range(4):
        idx = jnp.arange(128 * s, 128 * (s + 1), dtype=jnp.int32)
        g, wnll = grad_and_nll(state, idx)
        np.testing.assert_allclose(np.asarray(wnll), arrays[f"step{s}/window_nll"], atol=2e-5,
                                   err_msg=f"step {s}: per-window NLL")
        ref_g = _flat(_grads(arrays, s))
        for k, x in _flat(g).items():
            tol = 5e-3 if k == SOFT else 2e-4
            np.testing.assert_allclose(x, ref_g[k], atol=tol, err_msg=f"step {s}: grad {k}")

        state, m = step(state, data, idx, jnp.float32(0.0), jax.random.PRNGKey(0), 16)
        assert abs(float(m[0]) - float(arrays[f"step{s}/loss"])) < 2e-6, f"step {s}: loss"
        after = _state(arrays, f"step{s}/after/")
        for col in ("params", "batch_stats"):
            ref = _flat(after[col])
            for k, x in _flat(state[col]).items():
                tol = 1e-4 if k == SOFT else 5e-5
                np.testing.assert_allclose(x, ref[k], atol=tol,
                                           err_msg=f"step {s}: {col} {k} after the step")

    # Eval mode after step 3 (the running statistics of all four steps).
    v = {"params": state["params"], "batch_stats": state["batch_stats"]}
    out = model.apply(v, data.rel[:64, :8], data.mask[:64], train=False)
    ev = np.asarray(nll_per_window(out, data.rel[:64, 8:], data.mask[:64]))
    np.testing.assert_allclose(ev, arrays["eval/window_nll_first64"], atol=5e-5)
