"""Other observation and prediction lengths than 8 / 12 (issue 50, defect 1): a run trained
with ``data.obs_len = 5`` and ``data.pred_len = 8`` evaluates and predicts at those lengths.
(The evaluation's forward program used to rebuild the model at 12 steps: flax's
``ScopeParamShapeError``.) The golden numbers at 8 / 12 are tests/lib/test_golden.py's."""

import jax
import numpy as np
import pytest

from kagt_jax.config import run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import evaluate_split, scene_key
from kagt_jax.evaluation.predict import Predictor
from kagt_jax.training.loop import train

from smoke_config import SMOKE


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    cfg = SMOKE.replace(data={"obs_len": 5, "pred_len": 8}, train={"epochs": 1})
    wd = tmp_path_factory.mktemp("lengths") / "run"
    r = train(cfg, wd, progress=False)
    assert np.isfinite(r["history"][-1]["val_loss"])
    return cfg, wd


def test_a_run_at_5_and_8_steps_evaluates_at_its_lengths(short_run):
    cfg, wd = short_run
    pred = Predictor.from_run(wd)
    data_cfg = run_data_config(cfg)
    assert (data_cfg.obs_len, data_cfg.pred_len) == (5, 8)
    split = load_split("eth", "test", data_cfg)
    assert split.pos.shape[1] == 13  # 5 observed + 8 predicted frames per window
    out = evaluate_split((pred.model_cfg, pred.variables), split, 4, scene_key(0, "eth"),
                         data_cfg, metrics=())
    assert np.all(np.isfinite(out["ade"])) and np.all(out["fde"] >= 0)
    # the K = 1 error is the mean's, at 8 steps: the same number from the Predictor's mean
    one = evaluate_split((pred.model_cfg, pred.variables), split.subset([0]), 4,
                         scene_key(0, "eth"), data_cfg, metrics=())
    world = split.world(0)  # [13, n, 2]
    got = pred.predict_batch(world[None, :5].transpose(0, 2, 1, 3), None, samples=3,
                             key=jax.random.key(1))
    n = world.shape[1]
    assert got.samples.shape == (1, 3, n, 8, 2)
    truth = world[5:].transpose(1, 0, 2)  # [n, 8, 2]
    mean_ade = np.linalg.norm(got.mean[0] - truth, axis=-1).mean(-1)
    np.testing.assert_allclose(mean_ade, one["mean_ade"], atol=2e-3)


def test_predict_takes_the_runs_observation_length(short_run):
    _, wd = short_run
    pred = Predictor.from_run(wd)
    assert (pred.obs_len, pred.pred_len) == (5, 8)
    out = pred.predict(np.cumsum(np.full((3, 5, 2), 0.4, np.float32), axis=1), samples=2)
    assert out.samples.shape == (2, 3, 8, 2)
    # a longer history: the run's last 5 steps are used
    obs8 = np.cumsum(np.full((3, 8, 2), 0.4, np.float32), axis=1) + np.arange(3)[:, None, None]
    np.testing.assert_array_equal(pred.predict(obs8, samples=2).samples,
                                  pred.predict(obs8[:, -5:], samples=2).samples)
