"""Issue 49: the social set decoder (``SetConfig.social``, ``SetConfig.joint_weight``):
attention across a window's pedestrians that ignores padding and follows the pedestrians,
the joint loss against a hand computation, and a fitted social set that evaluates as its
fit measured."""

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import DataConfig, ModelConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split
from kagt_jax.model.sample_set import SetConfig, head_net, scene_geometry, set_loss
from kagt_jax.model.weights import load_social_stgcnn
from kagt_jax.training.social_fit import extract_windows, fit_windows, window_loss

BASE = ModelConfig(variant="base", reshape="reference")


def _scene(B=2, N=5, seed=0):
    rng = np.random.default_rng(seed)
    rel = np.concatenate([np.zeros((B, 1, N, 2)), rng.normal(0.4, 0.2, (B, 7, N, 2))], 1)
    pos = np.cumsum(rel, 1) + rng.normal(0, 3, (B, 1, N, 2))
    return jnp.asarray(pos, jnp.float32), jnp.asarray(rel, jnp.float32)


def _net_and_params(N=5):
    cfg = SetConfig(k=3, hidden=16, depth=1, social=2)
    net = head_net(cfg, 12)
    pos, rel = _scene(N=N)
    feats = jnp.asarray(np.random.default_rng(1).normal(size=(2, N, 7)), jnp.float32)
    mask = jnp.ones((2, N))
    args = (jnp.zeros(7), jnp.ones(7))
    p = net.init(jax.random.key(0), feats, *args, None, (scene_geometry(pos, rel), mask))
    return net, p, feats, pos, rel, mask, args


def test_the_social_head_follows_its_pedestrians_and_ignores_padding():
    net, p, feats, pos, rel, mask, args = _net_and_params()
    run = lambda f, po, r, m: net.apply(p, f, *args, None, (scene_geometry(po, r), m))
    out = run(feats, pos, rel, mask)
    perm = jnp.array([3, 0, 4, 1, 2])
    got = run(feats[:, perm], pos[:, :, perm], rel[:, :, perm], mask[:, perm])
    np.testing.assert_allclose(got, out[:, perm], atol=1e-5)
    # a padded slot with anything in it changes nothing for the real ones
    f2 = jnp.concatenate([feats, 50 * jnp.ones((2, 1, 7))], 1)
    po2 = jnp.concatenate([pos, pos[:, :, :1] + 0.1], 2)
    r2 = jnp.concatenate([rel, rel[:, :, :1]], 2)
    m2 = jnp.concatenate([mask, jnp.zeros((2, 1))], 1)
    np.testing.assert_allclose(run(f2, po2, r2, m2)[:, :5], out, atol=1e-5)
    # and the others matter: moving one pedestrian changes another's tracks
    po3 = pos.at[:, :, 0].add(1.5)
    assert float(jnp.abs(run(feats, po3, rel, mask)[:, 1] - out[:, 1]).max()) > 1e-4


def test_a_pedestrian_alone_gets_no_attention_and_no_nan():
    net, p, feats, pos, rel, mask, args = _net_and_params()
    m = mask.at[:, 1:].set(0.0)
    out = net.apply(p, feats, *args, None, (scene_geometry(pos, rel), m))
    assert bool(jnp.all(jnp.isfinite(out)))


def test_window_loss_is_the_agent_loss_plus_the_joint_best_of_k():
    rng = np.random.default_rng(0)
    W, n, K, T = 3, 4, 5, 12
    tr = jnp.asarray(rng.normal(size=(W, n, K, T, 2)), jnp.float32)
    gt = jnp.asarray(rng.normal(size=(W, n, T, 2)), jnp.float32)
    mask = jnp.asarray([[1, 1, 1, 0], [1, 0, 0, 0], [0, 0, 0, 0]], jnp.float32)
    cfg = SetConfig(k=K, relax=0.1, fde_weight=0.5, mean_weight=0.2)
    per = np.asarray(set_loss(tr, gt, cfg))
    agent = (per * np.asarray(mask)).sum() / 4
    np.testing.assert_allclose(window_loss(tr, gt, mask, cfg), agent, rtol=1e-6)
    d = np.linalg.norm(np.asarray(tr) - np.asarray(gt)[:, :, None], axis=-1)
    err = d.mean(-1) + 0.5 * d[..., -1]  # [W, n, K]
    joint = []
    for w in range(2):  # the empty window does not count
        real = np.asarray(mask[w]) > 0
        scene = err[w, real].mean(0)
        joint.append(0.9 * scene.min() + 0.1 * scene.mean())
    cfg2 = SetConfig(k=K, relax=0.1, fde_weight=0.5, mean_weight=0.2, joint_weight=0.7)
    np.testing.assert_allclose(window_loss(tr, gt, mask, cfg2), agent + 0.7 * np.mean(joint),
                               rtol=1e-5)


def test_a_social_set_fits_and_evaluates_as_its_fit_measured():
    """Fitted on hotel's windows (a few, three epochs), served through the evaluation's
    batched sampler: the same val best-of-K as the fit measured, and the fit learns."""
    v = load_social_stgcnn("hotel")
    dc = DataConfig()
    tr = extract_windows(BASE, v, load_split("hotel", "train").subset(np.arange(150)), dc,
                         copies=2)
    val = load_split("hotel", "val").subset(np.arange(60))
    va = extract_windows(BASE, v, val, dc)
    assert sum(d["mask"].sum() for d in va.values()) == val.num_peds
    cfg = SetConfig(k=6, hidden=32, depth=2, epochs=3, batch=128, social=1, joint_weight=0.5)
    sv, rep = fit_windows(tr, va, cfg, log=None)
    assert rep["history"][-1]["train_loss"] < rep["history"][0]["train_loss"]
    got = evaluate_split(SampleSetSource((BASE, v), (sv, cfg)), val, 6, jax.random.PRNGKey(0),
                         metrics=())
    np.testing.assert_allclose(got["ade"].mean(), rep["val_ade"], atol=1e-5)
    assert {"params", "mean", "std"} == set(sv)
