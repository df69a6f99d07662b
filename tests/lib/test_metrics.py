import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.evaluation.baselines import constant_velocity, linear
from kagt_jax.evaluation.metrics import cross_scene_variance, pedestrian_errors, summarize, var_all


def _hand_case():
    # One window, two pedestrians, T = 2 future steps, K = 2 samples.
    gt = np.zeros((1, 2, 2, 2))
    pred = np.zeros((2, 1, 2, 2, 2))
    # sample 0: ped 0 errors (3, 4) -> ADE 3.5, FDE 4;  ped 1 errors (1, 1)
    pred[0, 0, 0, 0] = [3, 0]
    pred[0, 0, 1, 0] = [0, 4]
    pred[0, 0, 0, 1] = [1, 0]
    pred[0, 0, 1, 1] = [1, 0]
    # sample 1: ped 0 errors (1, 2) -> ADE 1.5, FDE 2;  ped 1 errors (5, 5)
    pred[1, 0, 0, 0] = [1, 0]
    pred[1, 0, 1, 0] = [2, 0]
    pred[1, 0, 0, 1] = [0, 5]
    pred[1, 0, 1, 1] = [0, 5]
    mask = np.ones((1, 2))
    return pred, gt, mask


@pytest.mark.core
def test_best_of_k_per_agent_and_joint_by_hand():
    pred, gt, mask = _hand_case()
    e = {k: np.asarray(v) for k, v in pedestrian_errors(pred, gt, mask).items()}
    np.testing.assert_allclose(e["ade"], [[1.5, 1.0]])
    np.testing.assert_allclose(e["fde"], [[2.0, 1.0]])
    # joint: sample 0 sums 3.5 + 1 = 4.5, sample 1 sums 1.5 + 5 = 6.5 -> 4.5
    np.testing.assert_allclose(e["joint_ade"], [4.5])
    np.testing.assert_allclose(e["joint_fde"], [5.0])  # min(4 + 1, 2 + 5)
    s = summarize({k: v.reshape(-1) for k, v in e.items()})
    assert abs(s["ade"] - 1.25) < 1e-6 and abs(s["fde"] - 1.5) < 1e-6
    assert abs(s["joint_ade"] - 2.25) < 1e-6
    # Var(ADE): best samples' pointwise errors are (1, 2) and (1, 1); ADE 1.25.
    want = np.sqrt(np.mean((np.array([1, 2, 1, 1]) - 1.25) ** 2))
    assert abs(s["var_ade"] - want) < 1e-6
    want_f = np.sqrt(np.mean((np.array([2.0, 1.0]) - 1.5) ** 2))
    assert abs(s["var_fde"] - want_f) < 1e-6


@pytest.mark.core
def test_fde_is_each_pedestrians_own_best_not_the_best_ade_samples():
    """Per agent, ADE and FDE take their minima over the K samples separately; joint, the
    minimum over k of the window's sums. Random tracks, the expectation in float64 numpy,
    on a case where the best-ADE sample is not the best-FDE sample for most pedestrians
    (issue 53: taking the FDE of the best-ADE sample passed every metrics test)."""
    rng = np.random.default_rng(4)
    K, B, T, N = 6, 3, 12, 4
    gt = np.cumsum(rng.normal(0.3, 0.2, (B, T, N, 2)), axis=1)
    pred = gt[None] + np.cumsum(rng.normal(0.0, 0.25, (K, B, T, N, 2)), axis=2)
    mask = np.ones((B, N))
    mask[2, 3] = 0.0
    d = np.linalg.norm(pred - gt[None], axis=-1)  # [K, B, T, N]
    ade_k, fde_k = d.mean(2), d[:, :, -1]  # [K, B, N]
    differ = np.argmin(ade_k, 0) != np.argmin(fde_k, 0)
    assert differ[mask > 0].mean() > 0.4  # the case tells the two rules apart
    e = {k: np.asarray(v, np.float64) for k, v in pedestrian_errors(
        jnp.asarray(pred, jnp.float32), jnp.asarray(gt, jnp.float32),
        jnp.asarray(mask, jnp.float32)).items()}
    np.testing.assert_allclose(e["ade"], ade_k.min(0) * mask, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(e["fde"], fde_k.min(0) * mask, rtol=1e-5, atol=1e-6)
    wrong = np.take_along_axis(fde_k, np.argmin(ade_k, 0)[None], 0)[0] * mask
    assert np.abs(e["fde"] - wrong).max() > 0.05  # the other rule is measurably different
    np.testing.assert_allclose(e["joint_ade"], (ade_k * mask).sum(-1).min(0), rtol=1e-5)
    np.testing.assert_allclose(e["joint_fde"], (fde_k * mask).sum(-1).min(0), rtol=1e-5)


@pytest.mark.core
def test_padding_is_ignored():
    pred, gt, mask = _hand_case()
    mask = np.array([[1.0, 0.0]])
    e = {k: np.asarray(v) for k, v in pedestrian_errors(pred, gt, mask).items()}
    assert e["ade"][0, 1] == 0 and e["joint_ade"][0] == 1.5


@pytest.mark.core
def test_table1_var_of_paper_linear_row():
    assert abs(cross_scene_variance([1.33, 0.39, 0.82, 0.62, 0.77]) - 0.096) < 5e-4


@pytest.mark.core
def test_var_all_pools_pedestrians():
    a = {"ade": np.array([1.0]), "fde": np.array([1.0]), "sq": np.array([1.0]),
         "fde_sq": np.array([1.0])}
    b = {"ade": np.array([3.0]), "fde": np.array([3.0]), "sq": np.array([9.0]),
         "fde_sq": np.array([9.0])}
    v = var_all([a, b])
    assert abs(v["ade"] - 1.0) < 1e-6 and abs(v["fde"] - 1.0) < 1e-6


def test_baselines_exact_on_lines():
    t = jnp.arange(8.0)
    obs = jnp.stack([0.5 * t + 1.0, -0.25 * t], axis=-1)[None, :, None, :]  # [1, 8, 1, 2]
    tf = jnp.arange(8.0, 20.0)
    fut = jnp.stack([0.5 * tf + 1.0, -0.25 * tf], axis=-1)[None, :, None, :]
    np.testing.assert_allclose(linear(obs), fut, atol=1e-5)
    np.testing.assert_allclose(constant_velocity(obs), fut, atol=1e-5)
    # Noise on the observation: the least-squares line still passes through the mean.
    noisy = obs.at[0, 3, 0, 0].add(0.4)
    assert float(jnp.abs(linear(noisy) - fut).max()) < 0.4


def test_evaluation_does_not_depend_on_batching():
    """Samples are drawn per (window, pedestrian): buckets and batch sizes change nothing."""
    import jax

    from kagt_jax.config import DataConfig, ModelConfig
    from kagt_jax.data import load_split
    from kagt_jax.evaluation.evaluate import evaluate_split, scene_summary
    from kagt_jax.model.weights import load_social_stgcnn

    split = load_split("zara1", "test")
    split = split.subset(np.arange(0, split.num_windows, 3))
    src = (ModelConfig(variant="base", reshape="reference"), load_social_stgcnn("zara1"))
    key = jax.random.PRNGKey(5)
    a = scene_summary(evaluate_split(src, split, 20, key, DataConfig(eval_buckets=(8, 16, 64))))
    b = scene_summary(evaluate_split(src, split, 20, key, DataConfig(eval_buckets=(16,)),
                                     nodes_per_batch=160))
    c = scene_summary(evaluate_split(src, split, 20, jax.random.PRNGKey(6), DataConfig()))
    for k in ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "var_ade"):
        assert abs(a[k] - b[k]) < 1e-6, k
    assert abs(a["ade"] - c["ade"]) > 1e-5  # the seed does matter


def test_models_share_one_scoring_program_per_batch_shape():
    """Two models of different configs evaluated on one batch shape: each compiles its own
    forward pass, the sampling and metrics compile once (kagt_jax.evaluation.programs), and
    the errors are those of the model's own output scored by that program."""
    import jax

    from kagt_jax.config import ModelConfig
    from kagt_jax.data import load_split, make_batch
    from kagt_jax.evaluation import programs
    from kagt_jax.model.network import TrajectoryModel, forward, init_variables
    from kagt_jax.model.weights import load_social_stgcnn

    split = load_split("zara1", "test")
    b = make_batch(split, np.arange(4), 16)
    key, ids = jax.random.PRNGKey(3), np.arange(4, dtype=np.int32)
    base = np.zeros((5, 24), np.float32)
    other = ModelConfig(variant="base")  # the default reshape: another program
    sources = [(ModelConfig(variant="base", reshape="reference"), load_social_stgcnn("zara1")),
               (other, init_variables(TrajectoryModel(other), jax.random.PRNGKey(0)))]
    programs._score_program.cache_clear()
    opts = programs.ProgramOptions(5, 8, 12, key, key, metrics=())
    errs = [programs.source_program(src, opts).errors(b, ids) for src in sources]
    score = programs._score_program(5, 8, "mc", 1.0, ())
    assert score._cache_size() == 1  # one compilation for both models
    assert not np.allclose(errs[0]["ade"], errs[1]["ade"])  # two different models
    cfg, v = sources[1]
    out = forward(TrajectoryModel(cfg).apply, v, b.pos, b.rel, b.mask, 8)
    again = score(out, b.pos, b.rel, b.mask, key, ids, base, np.float32(1.0))
    np.testing.assert_allclose(np.asarray(again["ade"]), np.asarray(errs[1]["ade"]), rtol=1e-6)
