"""Issue 49: the set head's anchors and trajectory basis (``SetConfig.anchors``,
``SetConfig.basis``): what the fit computes, that it starts where it says, and that a saved
set evaluates as its fit measured."""

import jax
import numpy as np
import pytest

from kagt_jax.config import DataConfig, ModelConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split
from kagt_jax.model.sample_set import SetConfig, head_offsets
from kagt_jax.model.weights import load_social_stgcnn
from kagt_jax.training.sample_set import (
    extract,
    fit_arrays,
    fit_epochs,
    head_shape,
    kmeans,
    load_sample_set,
    save_sample_set,
    target_offsets,
)

BASE = ModelConfig(variant="base", reshape="reference")


def _arrays(P=400, seed=0):
    """Flat arrays as ``extract`` gives them: random walkers whose futures bend."""
    rng = np.random.default_rng(seed)
    v = np.stack([rng.uniform(0.2, 1.0, P), rng.normal(0, 0.05, P)], -1).astype(np.float32)
    t = np.arange(1, 13, dtype=np.float32)[:, None]
    bend = rng.normal(0, 0.03, (P, 1, 2)).astype(np.float32) * t[None] ** 2
    gt = v[:, None] * t[None] + bend
    return {"feats": rng.normal(size=(P, 7)).astype(np.float32), "gt": gt, "v": v,
            "s": np.ones(P, np.float32)}


def test_target_offsets_are_the_future_less_constant_velocity_in_offset_units():
    d = _arrays()
    x = target_offsets(d)
    t = np.arange(1, 13)[:, None]
    np.testing.assert_allclose(x.reshape(-1, 12, 2), d["gt"] - d["v"][:, None] * t, atol=1e-5)
    d2 = {**d, "s": np.full(len(d["gt"]), 2.0, np.float32)}
    np.testing.assert_allclose(target_offsets(d2), x / 2, atol=1e-6)


def test_the_basis_is_orthonormal_and_holds_the_training_offsets():
    d = _arrays()
    shp = head_shape(d, SetConfig(basis=4))
    B, m = shp["basis"], shp["basis_mean"]
    assert B.shape == (4, 24) and m.shape == (24,) and "anchors" not in shp
    np.testing.assert_allclose(B @ B.T, np.eye(4), atol=1e-5)
    x = target_offsets(d)
    # quadratic bends in x and y: rank 2 about the mean, so 4 directions hold all of it
    np.testing.assert_allclose((x - m) @ B.T @ B + m, x, atol=1e-4)
    np.testing.assert_allclose(m, x.mean(0), atol=1e-6)
    assert head_shape(d, SetConfig()) == {}


def test_kmeans_finds_separated_clusters_and_puts_the_smallest_first():
    rng = np.random.default_rng(0)
    centres = np.array([[5.0, 0], [0, 0.1], [-5, 0], [0, 6]])
    x = np.concatenate([c + rng.normal(0, 0.1, (50, 2)) for c in centres])
    got = kmeans(x, 4, np.random.default_rng(1))
    assert np.abs(got[0] - [0, 0.1]).max() < 0.1  # the one nearest no offset first
    for c in centres:
        assert np.min(np.abs(got - c).max(-1)) < 0.1
    norms = np.sum(got * got, -1)
    assert np.all(np.diff(norms) >= 0)


@pytest.mark.parametrize("basis", [0, 5])
def test_with_anchors_each_sample_starts_near_its_own_centre(basis):
    """Before the first update the K samples are the k-means centres (the output layer's
    kernel is small, not zero): far apart, unlike the start without anchors."""
    d = _arrays()
    cfg = SetConfig(k=6, hidden=16, depth=2, epochs=1, batch=400, lr=1e-12, anchors=True,
                    basis=basis)
    shp = head_shape(d, cfg)
    a = shp["anchors"]
    assert a.shape == (6, basis or 24)
    want = a @ shp["basis"] + shp["basis_mean"] if basis else a
    sv, _ = fit_arrays(d, d, cfg, log=None)
    off = np.asarray(head_offsets(sv, d["feats"], cfg, 12)).reshape(len(d["gt"]), 6, 24)
    spread = np.abs(want[:, None] - want[None]).max()
    assert np.abs(off - want[None]).max() < 0.2 * spread
    plain = SetConfig(k=6, hidden=16, depth=2, epochs=1, batch=400, lr=1e-12)
    sv0, _ = fit_arrays(d, d, plain, log=None)
    off0 = np.asarray(head_offsets(sv0, d["feats"], plain, 12))
    assert np.abs(off0).max() < 0.2 * spread


def test_a_basis_head_learns_and_its_tracks_lie_in_the_basis():
    d = _arrays(P=800)
    cfg = SetConfig(k=4, hidden=32, epochs=6, batch=100, basis=3, anchors=True)
    rows = [r for r, _ in fit_epochs(d, d, cfg)]
    assert rows[-1]["val_ade"] < rows[0]["val_ade"]
    sv, _ = fit_arrays(d, d, cfg, log=None)
    off = np.asarray(head_offsets(sv, d["feats"], cfg, 12)).reshape(-1, 24)
    B, m = np.asarray(sv["basis"]), np.asarray(sv["basis_mean"])
    np.testing.assert_allclose((off - m) @ B.T @ B + m, off, atol=1e-4)


def test_a_basis_set_saved_and_served_evaluates_as_its_fit_measured(tmp_path):
    """Saved with its basis, loaded with its config, served through the evaluation's
    batched sampler: the same val best-of-K as the fit measured."""
    v = load_social_stgcnn("hotel")
    dc = DataConfig()
    tr = extract(BASE, v, load_split("hotel", "train").subset(np.arange(200)), dc, copies=2)
    val = load_split("hotel", "val").subset(np.arange(100))
    va = extract(BASE, v, val, dc)
    cfg = SetConfig(k=6, hidden=32, epochs=3, batch=128, basis=6, anchors=True)
    sv, rep = fit_arrays(tr, va, cfg, log=None)
    save_sample_set(tmp_path, sv, rep)
    sv2, cfg2 = load_sample_set(tmp_path)
    assert cfg2 == cfg and set(sv2) == {"params", "mean", "std", "basis", "basis_mean"}
    got = evaluate_split(SampleSetSource((BASE, v), (sv2, cfg2)), val, 6,
                         jax.random.PRNGKey(0), metrics=())
    np.testing.assert_allclose(got["ade"].mean(), rep["val_ade"], atol=1e-5)
