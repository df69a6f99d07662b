"""Field metrics (issue 21): hand-computed cases for Col-I/II, COL, TCC, KDE-NLL and the
TrajNet++ categories."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.evaluation.categories import CATEGORIES, categorize
from kagt_jax.evaluation.metrics import (
    KDE_COV_FLOOR,
    KDE_LOG_FLOOR,
    METRICS,
    col,
    col1,
    col1_k1,
    col2,
    col2_k1,
    kde_nll_per_ped,
    pedestrian_errors,
    summarize,
    tcc,
)

T = 12


def _line(start, step, t=T):
    """``[t, 2]`` positions from ``start`` moving ``step`` per frame."""
    return np.asarray(start, np.float32) + np.arange(1, t + 1)[:, None] * np.asarray(
        step, np.float32)


def _scene(*paths):
    """``[1, T, N, 2]`` from ``N`` paths ``[T, 2]``."""
    return jnp.asarray(np.stack(paths, axis=1)[None])


@pytest.mark.core
def test_walkers_into_each_other_collide_and_parallel_ones_do_not():
    # Head-on: from x = -3 and x = +3 at 0.25 m per step; they meet at step 12.
    a, b = _line([-3.0, 0.0], [0.25, 0.0]), _line([3.0, 0.0], [-0.25, 0.0])
    # Parallel: 1 m apart, same velocity.
    c, d = _line([0.0, 5.0], [0.3, 0.0]), _line([0.0, 6.0], [0.3, 0.0])
    pred = _scene(a, b, c, d)  # [1, T, 4, 2]
    mask = jnp.ones((1, 4))
    k = pred[None]  # K = 1
    for fn in (col1, col):
        np.testing.assert_array_equal(np.asarray(fn(k, pred, mask)), [[1, 1, 0, 0]])
    np.testing.assert_array_equal(np.asarray(col1_k1(k, pred, mask, pred)), [[1, 1, 0, 0]])
    # A padded neighbour never counts: without b, a collides with nobody.
    np.testing.assert_array_equal(np.asarray(col1(k, pred, jnp.array([[1.0, 0, 1, 1]]))),
                                  [[0, 0, 0, 0]])


@pytest.mark.core
def test_col_ii_is_against_the_true_neighbours_and_col_i_against_the_predicted():
    a = _line([-3.0, 0.0], [0.25, 0.0])  # a's prediction walks into b's true path
    b_true = _line([3.0, 0.0], [-0.25, 0.0])
    b_pred = _line([3.0, 4.0], [-0.25, 0.0])  # b's prediction is 4 m away
    gt = _scene(a, b_true)
    pred = _scene(a, b_pred)[None]
    mask = jnp.ones((1, 2))
    # a's prediction meets b's truth; b's prediction (4 m off) never meets a's truth.
    np.testing.assert_array_equal(np.asarray(col2(pred, gt, mask)), [[1, 0]])
    np.testing.assert_array_equal(np.asarray(col2_k1(pred, gt, mask, pred[0])), [[1, 0]])
    np.testing.assert_array_equal(np.asarray(col1(pred, gt, mask)), [[0, 0]])


@pytest.mark.core
def test_collision_between_steps_is_seen_at_the_segment_midpoint():
    # Crossing paths that are 0.5 m apart at both ends of a segment and meet in its middle.
    a = np.array([[0.0, -0.25]] * T, np.float32)
    b = np.array([[0.0, 0.25]] * T, np.float32)
    a[5:], b[5:] = [[0.0, 0.25]], [[0.0, -0.25]]  # they swap sides between steps 4 and 5
    pred = _scene(a, b)[None]
    mask = jnp.ones((1, 2))
    np.testing.assert_array_equal(np.asarray(col1(pred, pred[0], mask)), [[1, 1]])
    np.testing.assert_array_equal(np.asarray(col(pred, pred[0], mask)), [[0, 0]])  # steps only


@pytest.mark.core
def test_col_is_the_share_of_samples():
    a = _line([-3.0, 0.0], [0.25, 0.0])
    b = _line([3.0, 0.0], [-0.25, 0.0])
    far = _line([3.0, 9.0], [-0.25, 0.0])
    pred = jnp.stack([_scene(a, b), _scene(a, far), _scene(a, far), _scene(a, far)])
    mask = jnp.ones((1, 2))
    np.testing.assert_allclose(np.asarray(col(pred, pred[0], mask)), [[0.25, 0.25]])
    np.testing.assert_allclose(np.asarray(col1(pred, pred[0], mask)), [[0.25, 0.25]])


@pytest.mark.core
def test_tcc_of_a_perfect_and_an_inverted_prediction():
    gt = _scene(_line([0.0, 0.0], [0.3, 0.1]) + np.sin(np.arange(T))[:, None] * 0.05)
    mask = jnp.ones((1, 1))
    np.testing.assert_allclose(np.asarray(tcc(gt[None], gt, mask)), [[1.0]], atol=1e-5)
    # Scaled and shifted: still a perfect correlation.
    np.testing.assert_allclose(np.asarray(tcc((2 * gt + 1)[None], gt, mask)), [[1.0]],
                               atol=1e-5)
    inv = 2 * gt[:, :1] - gt  # reflected about the first step: r = -1 in x and y
    np.testing.assert_allclose(np.asarray(tcc(inv[None], gt, mask)), [[-1.0]], atol=1e-5)
    # Constant truth in y: y is left out, x alone decides.
    flat = _scene(_line([0.0, 0.0], [0.3, 0.0]))
    np.testing.assert_allclose(np.asarray(tcc(flat[None], flat, mask)), [[1.0]], atol=1e-5)


@pytest.mark.core
def test_kde_of_identical_samples_is_the_floor_gaussian():
    gt = _scene(_line([0.0, 0.0], [0.3, 0.0]))
    s = jnp.broadcast_to((gt + 0.001)[None], (50, *gt.shape))  # 50 identical samples, 1 mm off
    got = float(kde_nll_per_ped(s, gt, jnp.ones((1, 1)))[0, 0])
    # N(x; mu, floor * I) in 2-d at distance sqrt(2) mm.
    want = -(-0.5 * 2 * 0.001 ** 2 / KDE_COV_FLOOR - math.log(2 * math.pi * KDE_COV_FLOOR))
    assert got == pytest.approx(want, rel=1e-4)
    far = float(kde_nll_per_ped(s + 10.0, gt, jnp.ones((1, 1)))[0, 0])
    assert far == pytest.approx(-KDE_LOG_FLOOR)  # clipped at -20 per step


@pytest.mark.core
def test_kde_of_gaussian_samples_approaches_the_true_density():
    gt = jnp.zeros((1, T, 1, 2))
    s = jax.random.normal(jax.random.PRNGKey(0), (20000, 1, T, 1, 2)) * 0.5
    got = float(kde_nll_per_ped(s, gt, jnp.ones((1, 1)))[0, 0])
    # The KDE of N(0, 0.25 I) is N(0, 0.25 (1 + S^(-1/3)) I); at its centre:
    var = 0.25 * (1 + 20000 ** (-1 / 3))
    assert got == pytest.approx(math.log(2 * math.pi * var), abs=0.02)


def test_categories_by_hand():
    obs = 8
    t = 20
    static = np.zeros((t, 2), np.float32) + [10.0, 10.0]
    static[:, 0] += np.linspace(0, 0.5, t)  # 0.5 m in all: static
    linear = _line([0.0, -20.0], [0.4, 0.0], t)  # straight, far from everyone
    # Walks straight at a standing pedestrian 3 m ahead: interacting (and not linear: it
    # turns after the observation).
    inter = _line([-30.0, 30.0], [0.4, 0.0], t)
    inter[obs:] = inter[obs - 1] + np.arange(1, t - obs + 1)[:, None] * [0.3, 0.3]
    ahead = np.zeros((t, 2), np.float32) + inter[obs] + [3.0, 3.0]
    ahead[:, 0] += np.linspace(0, 2.0, t)  # moves 2 m: not static itself
    turn = _line([40.0, 40.0], [0.4, 0.0], t)  # turns, nobody around: non-linear
    turn[obs:] = turn[obs - 1] + np.arange(1, t - obs + 1)[:, None] * [0.0, -0.4]
    pos = jnp.asarray(np.stack([static, linear, inter, ahead, turn], 1)[None])
    codes = np.asarray(categorize(pos, jnp.ones((1, 5)), obs))[0]
    assert [CATEGORIES[c - 1] for c in codes[[0, 1, 2, 4]]] == [
        "static", "linear", "interacting", "non-linear"]
    assert np.asarray(categorize(pos, jnp.array([[1.0, 1, 1, 0, 1]]), obs))[0, 3] == 0


def test_every_registered_metric_runs_and_summarizes():
    key = jax.random.PRNGKey(1)
    gt = jax.random.normal(key, (2, T, 3, 2)).cumsum(1)
    pred = gt[None] + jax.random.normal(key, (5, 2, T, 3, 2)) * 0.3
    mask = jnp.array([[1.0, 1, 0], [1, 1, 1]])
    errs = {k: np.asarray(v) for k, v in pedestrian_errors(pred, gt, mask).items()}
    for name in METRICS:
        assert errs[name].shape == (2, 3)
        assert np.all(errs[name][0, 2] == 0)  # padding
    real = np.asarray(mask) > 0
    s = summarize({k: v[real] for k, v in errs.items() if v.ndim == 2})
    for name in METRICS:
        assert math.isfinite(s[name]), name


def test_eval_cli_metrics_kde_and_categories(tmp_path, capsys):
    from kagt_jax.commands.eval import main

    out = tmp_path / "r.json"
    assert main(["--scene", "hotel", "--metrics", "col1,tcc", "--kde-samples", "64",
                 "--by-category", "--baselines", "cv", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Col-I (share" in text and "TCC" in text and "KDE-NLL" in text
    assert "Col-II" not in text and "miss rate" not in text
    assert "By TrajNet++ category" in text and "interacting" in text
    import json

    res = json.loads(out.read_text())
    m = res["models"]["social-stgcnn"]
    assert res["kde_samples"] == 64 and res["metrics"] == ["col1", "tcc"]
    assert math.isfinite(m["scenes"]["hotel"]["kde_nll"])
    assert math.isnan(res["models"]["cv"]["scenes"]["hotel"]["kde_nll"])  # deterministic
    cats = m["categories"]["all"]
    assert sum(c["n_peds"] for c in cats.values()) == m["scenes"]["hotel"]["n_peds"]
    # Pooled per-category ADE recombines to the scene's ADE.
    ade = sum(c["ade"] * c["n_peds"] for c in cats.values()) / m["scenes"]["hotel"]["n_peds"]
    assert ade == pytest.approx(m["scenes"]["hotel"]["ade"], rel=1e-9)


def test_eval_cli_refuses_an_unknown_metric(capsys):
    from kagt_jax.commands.eval import main

    assert main(["--scene", "hotel", "--metrics", "col1,nope"]) == 2
    assert "--metrics: unknown 'nope'" in capsys.readouterr().err


def test_default_metrics_leave_the_sample_collisions_to_be_asked_for():
    from argparse import Namespace

    from kagt_jax.commands.eval import metric_names

    def names(spec):
        return metric_names(Namespace(metrics=spec, kde_samples=None))

    assert names("default") == (["miss_rate", "col1_k1", "col2_k1", "tcc"], False)
    assert names("default,col1") == (["miss_rate", "col1_k1", "col2_k1", "tcc", "col1"], False)
    assert names("all") == (list(METRICS), True)
    assert names("none") == ([], False)
