"""Extending the library, each by one declaration (issue 33, item 6): a baseline, a metric, a
sampler, a model variant and a new kind of evaluation source. Each test declares its
extension, uses it through the public API, and removes it again."""

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import ModelConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.baselines import BASELINES, constant_velocity
from kagt_jax.evaluation.evaluate import evaluate_split
from kagt_jax.evaluation.metrics import METRICS
from kagt_jax.evaluation.programs import Program, source_program
from kagt_jax.model.network import TrajectoryModel
from kagt_jax.model.sampling import SAMPLERS, pedestrian_noise
from kagt_jax.model.weights import load_social_stgcnn
from kagt_jax.variants import VARIANTS

KEY = jax.random.PRNGKey(0)


@pytest.fixture(scope="module")
def hotel():
    return load_split("hotel", "test").subset(np.arange(40))


def _declared(registry, name, fn=None, **kw):
    registry.register(name, fn, **kw)
    return name


def test_a_baseline_is_one_declaration(hotel):
    """Standing still, declared in BASELINES: scored like any baseline, its ADE the mean
    distance of the future from the last observed point."""
    name = _declared(BASELINES, "stand_still",
                     lambda obs, T: jnp.repeat(obs[:, -1:], T, axis=1),
                     label="stand still", sampled=False)
    try:
        got = evaluate_split(name, hotel, 20, KEY, metrics=())
        pos = hotel.pos[:, :, :, :]
        d = np.linalg.norm(pos[:, 8:] - pos[:, 7:8], axis=-1).mean(1)  # [W, N]
        np.testing.assert_allclose(np.sort(got["ade"]), np.sort(d[hotel.mask > 0]), atol=1e-5)
    finally:
        BASELINES.unregister(name)
    assert "stand_still" not in BASELINES


def test_a_metric_is_one_declaration(hotel):
    """The worst step's error of the K = 1 prediction, declared in METRICS: computed per
    pedestrian and summarised with the others."""
    def worst(pred, gt, mask, mean):
        return jnp.max(jnp.sqrt(jnp.sum(jnp.square(mean - gt), -1)), axis=1) * mask

    name = _declared(METRICS, "worst_step_k1", worst, label="worst step, K = 1",
                     by_default=False)
    try:
        got = evaluate_split("cv", hotel, 20, KEY, metrics=(name,))
        assert np.all(got[name] >= got["fde"] - 1e-6)  # at least the final step's error
    finally:
        METRICS.unregister(name)


def test_a_sampler_is_one_declaration(hotel):
    """Antithetic pairs (sample 2j + 1 mirrors sample 2j), declared in SAMPLERS: the released
    Base scored with it; its K = 20 are 10 mirrored pairs about the mean."""
    def antithetic(key, ids, n, k, steps, base=None, coherence=1.0):
        z = pedestrian_noise(key, ids, n, k // 2, steps)
        return jnp.stack([z, -z], 1).reshape((k,) + z.shape[1:])

    name = _declared(SAMPLERS, "antithetic", antithetic, label="antithetic pairs",
                     result_kwargs=None, needs_base=False, learned=False)
    try:
        model = (ModelConfig(variant="base", reshape="reference"), load_social_stgcnn("hotel"))
        got = evaluate_split(model, hotel, 20, KEY, metrics=(), sampler=name)
        mc = evaluate_split(model, hotel, 20, KEY, metrics=())
        assert np.isfinite(got["ade"]).all() and not np.allclose(got["ade"], mc["ade"])
        np.testing.assert_allclose(got["mean_ade"], mc["mean_ade"])  # the same mean
    finally:
        SAMPLERS.unregister(name)


def test_a_sampler_declared_anew_gets_a_program_of_its_own(hotel):
    """The compiled programs are cached by their arguments, the sampler's name among them;
    one declared again under the same name must not run the old one's program (issue 50,
    defect 6)."""
    model = (ModelConfig(variant="base", reshape="reference"), load_social_stgcnn("hotel"))

    def scaled(c):
        def noise(key, ids, n, k, steps, base=None, coherence=1.0):
            return c * pedestrian_noise(key, ids, n, k, steps)
        return noise

    got = []
    for c in (0.0, 1.0):  # 0: every sample is the mean
        name = _declared(SAMPLERS, "scaled", scaled(c), label="scaled", result_kwargs=None,
                         needs_base=False, learned=False)
        try:
            got.append(evaluate_split(model, hotel, 20, KEY, metrics=(), sampler=name))
        finally:
            SAMPLERS.unregister(name)
    np.testing.assert_allclose(got[0]["ade"], got[0]["mean_ade"], rtol=1e-5)
    # the second declaration's own noise: a stale program would repeat the first's numbers
    assert not np.allclose(got[1]["ade"], got[0]["ade"])
    assert got[1]["ade"].mean() < got[0]["ade"].mean()


def test_a_variant_is_one_declaration():
    """The kernel graph with the temporal attention graph, declared in VARIANTS: the model
    builds it from the entry's fields and runs."""
    name = _declared(VARIANTS, "kt_graph", label="kernel + temporal", spatial="kernel",
                     temporal=True)
    try:
        m = TrajectoryModel(ModelConfig(variant=name))
        B, T, N = 2, 8, 3
        rel = jax.random.normal(KEY, (B, T, N, 2)) * 0.1
        pos = jnp.cumsum(rel, axis=1)
        mask = jnp.ones((B, N))
        v = m.init(KEY, rel, mask, obs_pos=pos)
        out = m.apply(v, rel, mask, obs_pos=pos)
        assert out.shape == (B, 12, N, 5) and jnp.isfinite(out).all()
        base = TrajectoryModel(ModelConfig(variant="base")).init(KEY, rel, mask, obs_pos=pos)
        assert len(jax.tree_util.tree_leaves(v)) > len(jax.tree_util.tree_leaves(base))
    finally:
        VARIANTS.unregister(name)


@dataclass(frozen=True)
class Slower:
    """A new kind of source: constant velocity at a fraction of the observed speed."""

    factor: float


@source_program.register
def _(source: Slower, opts) -> Program:
    cv = source_program("cv", opts)

    def errors(b, ids):
        obs = b.pos[:, :opts.obs_len]
        pred = obs[:, -1:] + (constant_velocity(obs, opts.pred_len) - obs[:, -1:]) * source.factor
        gt = b.pos[:, opts.obs_len:]
        ade = jnp.mean(jnp.sqrt(jnp.sum(jnp.square(pred - gt), -1)), 1) * b.mask
        return {**cv.errors(b, ids), "ade": ade}

    return Program(errors, None)


def test_a_new_kind_of_source_is_one_registration(hotel):
    """``Slower(1.0)`` is constant velocity; ``Slower(0.5)`` differs."""
    same = evaluate_split(Slower(1.0), hotel, 20, KEY, metrics=())
    cv = evaluate_split("cv", hotel, 20, KEY, metrics=())
    np.testing.assert_allclose(same["ade"], cv["ade"], atol=1e-5)
    half = evaluate_split(Slower(0.5), hotel, 20, KEY, metrics=())
    assert not np.allclose(half["ade"], cv["ade"])
