"""The Base (Social-STGCNN) port against the released weights and the reference's facts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import SCENES, ModelConfig
from kagt_jax.data import load_split, make_batch
from kagt_jax.evaluation.evaluate import evaluate_split, scene_summary
from kagt_jax.model.graph import base_adjacency, pair_sqdist
from kagt_jax.model.network import TrajectoryModel
from kagt_jax.model.weights import WeightsError, import_social_stgcnn, load_social_stgcnn

BASE = ModelConfig(variant="base", reshape="reference")


def numpy_laplacian(rel):
    """float64 loops from ARCH.md: kernel 1/||d|| (0 if equal), diag 1, I - D^-1/2 A D^-1/2."""
    T, N, _ = rel.shape
    out = np.zeros((T, N, N))
    for t in range(T):
        A = np.eye(N)
        for i in range(N):
            for j in range(N):
                if i != j:
                    d = np.sqrt(((rel[t, i] - rel[t, j]) ** 2).sum())
                    A[i, j] = 0.0 if d == 0 else 1.0 / d
        deg = A.sum(1)
        out[t] = np.eye(N) - A / np.sqrt(np.outer(deg, deg))
    return out


def test_base_adjacency_matches_numpy_and_ignores_padding():
    s = load_split("zara1", "test")
    w = int(np.argmax(s.n))
    n = int(s.n[w])
    b = make_batch(s, np.array([w]), 32)
    a = np.asarray(base_adjacency(jnp.asarray(b.rel[:, :8]), jnp.asarray(b.mask)))[0]
    ref = numpy_laplacian(s.rel[w, :8, :n].astype(np.float64))
    np.testing.assert_allclose(a[:, :n, :n], ref, atol=2e-5)
    assert np.all(a[:, n:, :] == 0) and np.all(a[:, :, n:] == 0)
    assert np.all(a[0] == 0)  # frame 0: all displacements zero -> zero matrix
    np.testing.assert_allclose(a, np.swapaxes(a, -1, -2), atol=1e-6)


def test_pair_sqdist_is_the_squared_distance_of_every_pair():
    p = np.random.default_rng(0).normal(size=(3, 7, 2)).astype(np.float32) * 5.0
    d = np.asarray(jax.jit(pair_sqdist)(jnp.asarray(p)))
    ref = np.sum((p[:, :, None].astype(np.float64) - p[:, None].astype(np.float64)) ** 2, -1)
    np.testing.assert_allclose(d, ref, rtol=1e-6, atol=1e-6)
    assert np.all(d == np.swapaxes(d, -1, -2)) and np.all(np.diagonal(d, 0, 1, 2) == 0)


_APPLY = jax.jit(TrajectoryModel(BASE).apply)  # one program per shape, not one per op


def _forward(variables, b):
    return np.asarray(_APPLY(variables, jnp.asarray(b.rel[:, :8]), jnp.asarray(b.mask)))


def test_base_padding_invariance():
    s = load_split("hotel", "test")
    v = load_social_stgcnn("hotel")
    # One window of each pedestrian count (every size the padding must hide), in file order.
    idx = np.sort(np.unique(s.n, return_index=True)[1])
    for w in idx:
        n = int(s.n[w])
        own = _forward(v, make_batch(s, np.array([w]), n))[0]
        big = _forward(v, make_batch(s, np.array([w]), 64))[0]
        np.testing.assert_allclose(big[:, :n], own, atol=1e-5)
        assert np.all(big[:, n:] == 0)
    # A batch of several windows gives each one the same result as alone.
    batch = _forward(v, make_batch(s, idx[:8], 16))
    for j, w in enumerate(idx[:8]):
        n = int(s.n[w])
        own = _forward(v, make_batch(s, np.array([w]), n))[0]
        np.testing.assert_allclose(batch[j, :, :n], own, atol=1e-5)


@pytest.mark.parametrize("scene", ["eth", "hotel"])
def test_golden_mean_trajectory_matches_reference(scene):
    # EVAL.md, "mean-only (mu, no sampling)": deterministic, so a tight tolerance.
    want = {"eth": (0.9880, 1.8037), "hotel": (0.6574, 1.3216)}[scene]
    s = load_split(scene, "test")
    r = scene_summary(evaluate_split((BASE, load_social_stgcnn(scene)), s, samples=1))
    assert abs(r["mean_ade"] - want[0]) < 6e-4
    assert abs(r["mean_fde"] - want[1]) < 6e-4


def test_golden_best_of_20_hotel_fixed_seed():
    # EVAL.md: hotel per-pedestrian best-of-20 0.4095 / 0.6789 (mean of 3 torch seeds).
    s = load_split("hotel", "test")
    key = jax.random.fold_in(jax.random.PRNGKey(0), SCENES.index("hotel"))
    r = scene_summary(evaluate_split((BASE, load_social_stgcnn("hotel")), s, 20, key))
    assert abs(r["ade"] - 0.4095) < 0.015
    assert abs(r["fde"] - 0.6789) < 0.03
    # The transpose variant (a wrong port) scores ~7 m with the same weights.
    bad = ModelConfig(variant="base", reshape="transpose")
    rb = scene_summary(evaluate_split((bad, load_social_stgcnn("hotel")), s, 20, key))
    assert rb["ade"] > 3.0


def test_importer_names_missing_and_misshapen_keys():
    with np.load(
        __import__("kagt_jax.model.weights", fromlist=["x"]).default_weights_dir()
        / "social_stgcnn_eth.npz"
    ) as z:
        arrays = {k: z[k] for k in z.files}
    ok = import_social_stgcnn(arrays)
    assert ok["params"]["txpcnn"]["conv_0"]["kernel"].shape == (3, 3, 8, 12)
    missing = dict(arrays)
    del missing["tpcnns.2.weight"]
    with pytest.raises(WeightsError, match=r"missing array 'tpcnns\.2\.weight'"):
        import_social_stgcnn(missing, "x.npz")
    wrong = dict(arrays)
    wrong["st_gcns.0.tcn.2.weight"] = np.zeros((5, 5, 3, 3), np.float32)
    with pytest.raises(WeightsError, match=r"'st_gcns\.0\.tcn\.2\.weight' has shape"):
        import_social_stgcnn(wrong, "x.npz")
    strings = dict(arrays)  # issue 20: a wrong dtype names the key, no internal error
    strings["tpcnns.2.bias"] = np.array([str(i) for i in range(12)])
    with pytest.raises(WeightsError, match=r"'tpcnns\.2\.bias' holds <U\d+ values"):
        import_social_stgcnn(strings, "x.npz")
    with pytest.raises(WeightsError, match="not found"):
        load_social_stgcnn("eth", "/nonexistent/dir")
