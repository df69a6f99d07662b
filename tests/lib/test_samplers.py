"""Samplers (mc, qmc, coherent) and the test NLL of the evaluation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import ModelConfig
from kagt_jax.data import load_split, make_batch
from kagt_jax.evaluation.evaluate import evaluate_split
from kagt_jax.model.losses import nll_per_window
from kagt_jax.model.network import TrajectoryModel
from kagt_jax.model.sampling import (
    ar1_matrix,
    pedestrian_noise,
    sample_displacements,
    sampler_noise,
    sobol_base,
)
from kagt_jax.model.weights import load_social_stgcnn

KEY = jax.random.PRNGKey(5)
IDS = jnp.arange(64, dtype=jnp.int32)


@pytest.mark.core
def test_coherence_zero_is_mc_and_one_is_one_draw_per_sample():
    mc = pedestrian_noise(KEY, IDS, 3, 20, 12)
    c0 = sampler_noise("coherent", KEY, IDS, 3, 20, 12, coherence=0.0)
    np.testing.assert_allclose(c0, mc, atol=1e-6)
    c1 = sampler_noise("coherent", KEY, IDS, 3, 20, 12, coherence=1.0)
    np.testing.assert_allclose(c1, jnp.broadcast_to(mc[:, :, :1], mc.shape), atol=1e-6)
    # Every step stays a standard normal; neighbouring steps correlate by the coherence.
    z = np.asarray(sampler_noise("coherent", KEY, jnp.arange(2000), 2, 20, 12, coherence=0.6))
    assert abs(z.std() - 1) < 0.02 and abs(z.mean()) < 0.02
    r = np.corrcoef(z[:, :, 3].ravel(), z[:, :, 4].ravel())[0, 1]
    assert abs(r - 0.6) < 0.02
    L = np.asarray(ar1_matrix(12, 0.6))
    np.testing.assert_allclose((L * L).sum(1), 1.0, atol=1e-6)


@pytest.mark.core
def test_qmc_noise_is_standard_normal_and_more_even_than_mc():
    base = sobol_base(16, 24, seed=0)
    z = np.asarray(sampler_noise("qmc", KEY, jnp.arange(500), 4, 16, 12, base))
    assert z.shape == (16, 500, 12, 4, 2)
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1) < 0.02
    # Per pedestrian, the 16 shifted Sobol points are balanced: the sample mean of each
    # dimension strays from 0 far less than 16 independent normals would.
    m_q = np.abs(z.mean(axis=0)).mean()
    m_mc = np.abs(np.asarray(pedestrian_noise(KEY, jnp.arange(500), 4, 16, 12)).mean(0)).mean()
    assert m_q < 0.5 * m_mc
    with pytest.raises(ValueError, match="unknown sampler"):
        sampler_noise("nope", KEY, IDS, 3, 20, 12)


@pytest.fixture(scope="module")
def hotel():
    return (ModelConfig(variant="base", reshape="reference"), load_social_stgcnn("hotel"),
            load_split("hotel", "test"))


@pytest.mark.parametrize("sampler", ["qmc", "coherent"])
def test_samplers_do_not_depend_on_batching(hotel, sampler):
    mcfg, v, split = hotel
    a = evaluate_split((mcfg, v), split, 20, KEY, sampler=sampler, coherence=0.7)
    b = evaluate_split((mcfg, v), split, 20, KEY, sampler=sampler, coherence=0.7,
                       nodes_per_batch=128)
    for k in ("ade", "fde", "nll"):
        np.testing.assert_allclose(a[k], b[k], atol=2e-5)


def test_test_nll_equals_the_training_loss_on_the_same_windows(hotel):
    mcfg, v, split = hotel
    per_ped = evaluate_split((mcfg, v), split, 2, KEY)["nll"]
    # The training NLL of a window is the mean over its steps and pedestrians.
    model = TrajectoryModel(mcfg)
    idx = np.arange(split.num_windows)
    b = make_batch(split, idx, split.max_n)
    out = model.apply(v, b.rel[:, :8], b.mask, train=False, obs_pos=b.pos[:, :8])
    want = np.asarray(nll_per_window(out, b.rel[:, 8:], b.mask))
    starts = np.concatenate([[0], np.cumsum(split.n)[:-1]])
    got = np.add.reduceat(per_ped, starts) / split.n
    np.testing.assert_allclose(got, want, atol=2e-4)


def test_sampled_cv_with_no_spread_is_cv_and_is_batching_invariant(hotel):
    from kagt_jax.evaluation.evaluate import SampledCV

    split = hotel[2]
    zero = evaluate_split(SampledCV((0.0, 0.0)), split, 5, KEY)
    cv = evaluate_split("cv", split, 5, KEY)
    np.testing.assert_allclose(zero["ade"], cv["ade"], atol=1e-5)
    a = evaluate_split(SampledCV((0.3, 0.2)), split, 20, KEY)
    b = evaluate_split(SampledCV((0.3, 0.2)), split, 20, KEY, nodes_per_batch=64)
    np.testing.assert_allclose(a["ade"], b["ade"], atol=1e-5)
    assert a["ade"].mean() < cv["ade"].mean()  # sampling spread helps best-of-20


def test_sampled_cv_spreads_are_chosen_on_the_split_given(hotel):
    from kagt_jax.evaluation.evaluate import tune_sampled_cv

    val = load_split("hotel", "val")
    t = tune_sampled_cv(val, samples=5, headings=(0.0, 0.3), speeds=(0.0, 0.3))
    assert len(t["grid"]) == 4
    assert t["ade"] == min(r[2] for r in t["grid"])
    assert (t["heading_sd"], t["speed_sd"]) != (0.0, 0.0)


@pytest.mark.core
def test_drawn_displacements_have_the_predicted_mean_and_covariance():
    """``sample_displacements``: the draws' mean is mu and their covariance ``[[s1^2, rho s1
    s2], [rho s1 s2, s2^2]]`` (issue 53: a flipped sign of rho passed every sampler test).
    Four Gaussians of both signs of rho; n = 40000 draws each, so the standard error of a
    sample correlation is about (1 - rho^2) / sqrt(n) < 0.005 and of a mean sigma / sqrt(n):
    the bounds are 5 of them."""
    mu = np.array([[0.3, -0.2], [0.0, 0.5], [-1.0, 0.1], [0.2, 0.2]], np.float32)
    sig = np.array([[0.2, 0.5], [1.0, 0.3], [0.4, 0.4], [0.05, 0.1]], np.float32)
    rho = np.array([0.7, -0.6, 0.0, -0.95], np.float32)
    out = np.concatenate([mu, np.log(sig), np.arctanh(rho)[:, None]], -1)[None, None]
    n = 40000
    z = np.asarray(sample_displacements(jax.random.key(3), jnp.asarray(out), n))
    x = z[:, 0, 0].astype(np.float64)  # [n, 4, 2]
    se = 1.0 / np.sqrt(n)
    np.testing.assert_allclose(x.mean(0), mu, atol=5 * se * sig.max())
    np.testing.assert_allclose(x.std(0), sig, rtol=5 * se * 1.5)
    for i in range(4):
        r = np.corrcoef(x[:, i, 0], x[:, i, 1])[0, 1]
        assert abs(r - rho[i]) < 5 * se * (1 - rho[i] ** 2) + 1e-3, (i, r, rho[i])


@pytest.mark.core
def test_slots_draw_each_pedestrian_from_the_stream_of_its_number():
    """``sample_trajectories(..., ids, slots=)``: pedestrian j of window w draws the standard
    normals of the stream ``fold_in(fold_in(key, ids[w]), slots[w, j])``, the same draws
    wherever it sits, turned into samples by the Gaussians of its own slot; slots are only
    for the ``mc`` sampler with window ids."""
    from kagt_jax.model.sampling import sample_trajectories

    B, T, N, K = 2, 3, 4, 5
    out = jax.random.normal(jax.random.PRNGKey(1), (B, T, N, 5)) * 0.3
    last = jax.random.normal(jax.random.PRNGKey(2), (B, N, 2))
    key, ids = jax.random.PRNGKey(7), jnp.array([3, 11], jnp.int32)
    slots = jnp.array([[5, 0, 9, 2], [1, 4, 8, 6]], jnp.int32)
    got = np.asarray(sample_trajectories(key, out, last, K, ids=ids, slots=slots), np.float64)
    mu, sd = np.asarray(out[..., :2], np.float64), np.exp(np.asarray(out[..., 2:4], np.float64))
    r = np.tanh(np.asarray(out[..., 4], np.float64))
    for w in range(B):
        for j in range(N):
            kk = jax.random.fold_in(jax.random.fold_in(key, int(ids[w])), int(slots[w, j]))
            z = np.asarray(jax.random.normal(kk, (K, T, 2)), np.float64)
            dx = sd[w, :, j, 0] * z[..., 0]
            rw = r[w, :, j]
            dy = sd[w, :, j, 1] * (rw * z[..., 0] + np.sqrt(1 - rw ** 2) * z[..., 1])
            step = mu[w, :, j] + np.stack([dx, dy], -1)  # [K, T, 2]
            want = np.asarray(last, np.float64)[w, j] + np.cumsum(step, 1)
            np.testing.assert_allclose(got[:, w, :, j], want, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="slots are for"):
        sample_trajectories(key, out, last, K, slots=slots)
    with pytest.raises(ValueError, match="slots are for"):
        sample_trajectories(key, out, last, K, ids=ids, sampler="qmc", slots=slots)
