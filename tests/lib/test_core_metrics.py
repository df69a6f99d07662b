"""Core math, metrics: every function of ``evaluation/metrics.py`` against a float64 numpy
loop over samples, windows and pedestrians written from its definition (the ``core`` marker;
see tests/lib/test_core_graph.py). The cases are random, so the best-ADE and best-FDE samples,
and the per-agent and joint rules, differ somewhere (checked)."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.evaluation import metrics as me

pytestmark = pytest.mark.core

K, B, T, N = 5, 3, 6, 4


@pytest.fixture(scope="module")
def case():
    rng = np.random.default_rng(0)
    gt = np.cumsum(rng.normal(0.3, 0.2, (B, T, N, 2)), axis=1)
    pred = gt[None] + rng.normal(0, 0.4, (K, B, T, N, 2))
    pred[:, 0, :, 1] = pred[:, 0, :, 0] + 0.05  # two walkers side by side: collisions
    mask = np.ones((B, N))
    mask[1, 3] = mask[2, 2:] = 0.0
    mean = pred.mean(0)
    return pred, gt, mask, mean


def _j(*xs):
    return [jnp.asarray(x, jnp.float32) for x in xs]


def _close(a, b, tol=1e-5):
    np.testing.assert_allclose(np.asarray(a, np.float64), b, rtol=tol, atol=tol)


def test_best_of_k_errors_per_agent_and_joint_against_loops(case):
    pred, gt, mask, mean = case
    got = {k: np.asarray(v, np.float64) for k, v in
           me.pedestrian_errors(*_j(pred, gt, mask, mean), metrics=()).items()}
    differ = 0
    for b in range(B):
        for n in range(N):
            if not mask[b, n]:
                for k in ("ade", "fde", "sq", "fde_sq"):
                    assert got[k][b, n] == 0.0
                continue
            e = [np.linalg.norm(pred[s, b, :, n] - gt[b, :, n], axis=-1) for s in range(K)]
            ade = [x.mean() for x in e]
            fde = [x[-1] for x in e]
            best = int(np.argmin(ade))
            differ += best != int(np.argmin(fde))
            assert got["ade"][b, n] == pytest.approx(min(ade), rel=1e-5)
            assert got["fde"][b, n] == pytest.approx(min(fde), rel=1e-5)  # its own best
            assert got["sq"][b, n] == pytest.approx(np.mean(e[best] ** 2), rel=1e-5)
            assert got["fde_sq"][b, n] == pytest.approx(min(fde) ** 2, rel=1e-5)
    assert differ > 0
    per_agent_sum = got["ade"].sum(-1)
    for b in range(B):
        real = mask[b] > 0
        j_ade = min(np.linalg.norm(pred[s, b][:, real] - gt[b][:, real], axis=-1).mean(0).sum()
                    for s in range(K))
        j_fde = min(np.linalg.norm(pred[s, b, -1, real] - gt[b, -1, real], axis=-1).sum()
                    for s in range(K))
        assert got["joint_ade"][b] == pytest.approx(j_ade, rel=1e-5)
        assert got["joint_fde"][b] == pytest.approx(j_fde, rel=1e-5)
    assert np.all(got["joint_ade"] >= per_agent_sum - 1e-5)
    assert np.any(got["joint_ade"] > per_agent_sum + 1e-3)  # the joint rule is stricter
    # with no mean given, the K = 1 prediction is sample 0
    a = me.pedestrian_errors(*_j(pred, gt, mask), metrics=("col1_k1",))
    b = me.col1_k1(*_j(pred, gt, mask, pred[0]))
    np.testing.assert_array_equal(a["col1_k1"], b)


def test_miss_rate_against_loops(case):
    pred, gt, mask, mean = case
    for thr in (0.3, me.MISS_THRESHOLD_M):
        got = np.asarray(me.miss_rate(*_j(pred, gt, mask), threshold=thr))
        fde = np.linalg.norm(pred[:, :, -1] - gt[None, :, -1], axis=-1).min(0)
        _close(got, (fde > thr) * mask)
    assert np.asarray(me.miss_rate(*_j(pred, gt, mask), threshold=0.3)).sum() > 0


def _np_midpoints(x):
    out = []
    for t in range(x.shape[-3] - 1):
        out += [x[..., t, :, :], 0.5 * (x[..., t, :, :] + x[..., t + 1, :, :])]
    return np.stack(out + [x[..., -1, :, :]], axis=-3)


def _np_collides(a, b, mask, thr=me.COLLISION_M):
    """``a, b [T, N, 2]``: 1 where i of ``a`` comes within ``thr`` of another real j of ``b``
    at some step."""
    n = a.shape[-2]
    out = np.zeros(n)
    for i in range(n):
        for j in range(n):
            if i != j and mask[j] > 0 and np.min(np.linalg.norm(a[:, i] - b[:, j], axis=-1)) <= thr:
                out[i] = 1.0
    return out


def test_collision_metrics_against_loops(case):
    pred, gt, mask, mean = case
    _close(me._midpoints(*_j(gt)), _np_midpoints(gt))
    assert me._midpoints(*_j(gt)).shape == (B, 2 * T - 1, N, 2)
    pm, gm, mm = _np_midpoints(pred), _np_midpoints(gt), _np_midpoints(mean)
    want = {"col1": np.zeros((B, N)), "col2": np.zeros((B, N)), "col": np.zeros((B, N))}
    for b in range(B):
        for s in range(K):
            want["col1"][b] += _np_collides(pm[s, b], pm[s, b], mask[b]) / K
            want["col2"][b] += _np_collides(pm[s, b], gm[b], mask[b]) / K
            want["col"][b] += _np_collides(pred[s, b], pred[s, b], mask[b]) / K
    want["col1_k1"] = np.stack([_np_collides(mm[b], mm[b], mask[b]) for b in range(B)])
    want["col2_k1"] = np.stack([_np_collides(mm[b], gm[b], mask[b]) for b in range(B)])
    for name, w in want.items():
        w = w * mask
        got = np.asarray(getattr(me, name)(*_j(pred, gt, mask, mean)))
        _close(got, w)
        assert name.endswith("k1") or w.sum() > 0, name  # the case collides somewhere
    # a threshold of its own
    got = me._collides(*_j(gt[0], gt[0], mask[0]), threshold=10.0)
    _close(got, _np_collides(gt[0], gt[0], mask[0], 10.0))


def _real_slots(got, mask):
    """The real (window, pedestrian) slots, after checking that the padded ones are 0."""
    assert np.all(got[mask == 0] == 0.0)
    return [(b, n) for b in range(B) for n in range(N) if mask[b, n]]


def _pearson(a, b):
    a, b = a - a.mean(), b - b.mean()
    va, vb = (a * a).sum(), (b * b).sum()
    return None if va <= 1e-12 or vb <= 1e-12 else (a * b).sum() / math.sqrt(va * vb)


def test_tcc_against_loops(case):
    pred, gt, mask, mean = case
    pred, gt = pred.copy(), gt.copy()
    gt[0, :, 2, 1] = 1.5  # constant in y: only x counts
    gt[1, :, 0] = 0.7  # constant in both: NaN
    got = np.asarray(me.tcc(*_j(pred, gt, mask)), np.float64)
    for b, n in _real_slots(got, mask):
        best = np.argmin(np.sum((pred[:, b, -1, n] - gt[b, -1, n]) ** 2, -1))
        rs = [r for r in (_pearson(pred[best, b, :, n, c], gt[b, :, n, c]) for c in (0, 1))
              if r is not None]
        if not rs:
            assert np.isnan(got[b, n])
        else:
            assert got[b, n] == pytest.approx(np.mean(rs), rel=1e-4, abs=1e-5)


@pytest.mark.parametrize("S", [K, 2])  # 2: the unbiased covariance's S - 1 is 1
def test_kde_nll_against_loops(case, S):
    pred, gt, mask, mean = case
    pred = pred[:S]
    got = np.asarray(me.kde_nll_per_ped(*_j(pred, gt, mask)), np.float64)
    for b, n in _real_slots(got, mask):
        lp = []
        for t in range(T):
            s = pred[:, b, t, n]
            cov = np.cov(s.T) * S ** (-1 / 3) + np.eye(2) * me.KDE_COV_FLOOR
            r = gt[b, t, n] - s
            q = np.einsum("ki,ij,kj->k", r, np.linalg.inv(cov), r)
            dens = np.mean(np.exp(-0.5 * q)) / (2 * math.pi * math.sqrt(np.linalg.det(cov)))
            lp.append(max(math.log(dens) if dens > 0 else -np.inf, me.KDE_LOG_FLOOR))
        # two samples: a covariance of rank one plus the floor, ill-conditioned in float32
        tol = 1e-4 if S > 2 else 2e-3
        assert got[b, n] == pytest.approx(-np.mean(lp), rel=tol, abs=tol)


def test_gathering_and_summaries_against_numpy(case):
    pred, gt, mask, mean = case
    out = me.pedestrian_errors(*_j(pred, gt, mask, mean), metrics=("tcc", "miss_rate"))
    acc: dict = {}
    me.gather_real(out, mask, acc)
    me.gather_real(out, mask, acc)  # twice: the lists grow
    per = {k: np.concatenate(v) for k, v in acc.items()}
    real = mask > 0
    assert len(per["ade"]) == 2 * real.sum() and len(per["joint_ade"]) == 2 * B
    s = me.summarize(per)
    ade, fde = per["ade"].mean(), per["fde"].mean()
    assert s["ade"] == pytest.approx(ade) and s["fde"] == pytest.approx(fde)
    assert s["var_ade"] == pytest.approx(math.sqrt(per["sq"].mean() - ade ** 2), rel=1e-4)
    assert s["var_fde"] == pytest.approx(math.sqrt(per["fde_sq"].mean() - fde ** 2), rel=1e-4)
    assert s["n_peds"] == 2 * real.sum() and s["n_windows"] == 2 * B
    assert s["joint_ade"] == pytest.approx(per["joint_ade"].sum() / s["n_peds"])
    assert s["joint_fde"] == pytest.approx(per["joint_fde"].sum() / s["n_peds"])
    assert s["miss_rate"] == pytest.approx(per["miss_rate"].mean())
    per["tcc"][0] = np.nan  # a pedestrian without a value is left out of the mean
    assert me.summarize(per)["tcc"] == pytest.approx(np.nanmean(per["tcc"]))
    per["tcc"][:] = np.nan
    assert math.isnan(me.summarize(per)["tcc"])
    # Table 1's Var: the population variance; Table 2's VarAll: pooled pedestrians
    assert me.cross_scene_variance([1.0, 2.0, 4.0]) == pytest.approx(np.var([1.0, 2.0, 4.0]))
    half = {k: per[k][: real.sum()] for k in ("ade", "fde", "sq", "fde_sq")}
    other = {k: v * (4.0 if k.endswith("sq") else 2.0) for k, v in half.items()}
    va = me.var_all([half, other])
    pool = {k: np.concatenate([half[k], other[k]]) for k in half}
    assert va["ade"] == pytest.approx(math.sqrt(pool["sq"].mean() - pool["ade"].mean() ** 2))
    assert va["fde"] == pytest.approx(math.sqrt(pool["fde_sq"].mean()
                                                - pool["fde"].mean() ** 2))
    assert me.summarize({**per, "sq": per["ade"] ** 2 * 0.0})["var_ade"] == 0.0  # floored at 0


def test_default_metrics_are_the_by_default_declarations():
    want = tuple(n for n in me.METRICS if me.METRICS[n].params.get("by_default", True))
    assert me.default_metrics() == want
    assert "miss_rate" in want and "col1_k1" in want and "col1" not in want


def test_a_metric_declared_without_by_default_is_a_default_one():
    me.METRICS.register("_probe", lambda pred, gt, mask, mean: mask, label="probe")
    try:
        assert "_probe" in me.default_metrics()
    finally:
        me.METRICS.unregister("_probe")
    assert "_probe" not in me.default_metrics()


def test_per_pedestrian_errors_compute_the_metrics_asked_for_from_the_mean_given(case):
    """``pedestrian_errors(..., mean, metrics)``: exactly the base errors and the metrics
    named, and a K = 1 metric reads the ``mean`` given, not sample 0: pedestrians 100 m apart
    collide nowhere, two on one spot do."""
    pred, gt, mask, mean = case
    apart = pred[0] + 100.0 * np.arange(N)[None, None, :, None]
    together = apart.copy()
    together[1, :, 1] = together[1, :, 0]
    got = {}
    for name, m in (("apart", apart), ("together", together)):
        out = me.pedestrian_errors(*_j(pred, gt, mask, m), metrics=("col1_k1",))
        assert set(out) == {"ade", "fde", "sq", "fde_sq", "joint_ade", "joint_fde", "col1_k1"}
        _close(out["col1_k1"], np.asarray(me.col1_k1(*_j(pred, gt, mask, m))))
        got[name] = np.asarray(out["col1_k1"])
    assert got["apart"].sum() == 0.0
    assert got["together"][1, 0] == got["together"][1, 1] == 1.0


def test_a_final_error_of_exactly_the_threshold_is_no_miss():
    """A miss is a best-of-K final error *over* the threshold; the rate keeps the inputs'
    dtype."""
    gt = np.zeros((1, 3, 2, 2), np.float32)
    gt[..., 0] = 0.5
    pred = np.repeat(gt[None], 2, axis=0)
    pred[:, 0, -1, 0, 0] += me.MISS_THRESHOLD_M  # 2.0 m off: the threshold exactly
    pred[:, 0, -1, 1, 0] += me.MISS_THRESHOLD_M + 0.01
    mask = np.ones((1, 2), np.float32)
    got = me.miss_rate(*_j(pred, gt, mask))
    np.testing.assert_array_equal(np.asarray(got), [[0.0, 1.0]])
    half = [jnp.asarray(x, jnp.float16) for x in (pred, gt, mask)]
    assert me.miss_rate(*half).dtype == jnp.float16


def test_summaries_are_computed_in_float64_and_quietly():
    """Var, VarAll and the summaries of float32 inputs as of their float64 values (float32
    arithmetic loses the digits of a small spread around a large mean), and a metric with no
    finite value gives NaN without a warning."""
    import warnings

    v = np.float32([1e4 + 0.1, 1e4 + 0.2, 1e4 + 0.4, 1e4 + 0.7])
    assert me.cross_scene_variance(v) == np.var(np.asarray(v, np.float64))
    rng = np.random.default_rng(1)
    ade = np.float32(rng.normal(30.0, 0.01, 500))
    part = {"ade": ade, "fde": ade * 2, "sq": ade * ade, "fde_sq": 4 * ade * ade}
    a64 = np.asarray(ade, np.float64)
    sq64 = np.asarray(part["sq"], np.float64)
    want = math.sqrt(max(sq64.mean() - a64.mean() ** 2, 0.0))
    assert me.var_all([part, part])["ade"] == pytest.approx(want, rel=1e-9, abs=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s = me.summarize({**{k: np.asarray(x, np.float64) for k, x in part.items()},
                          "tcc": np.full(500, np.nan)})
    assert math.isnan(s["tcc"])


def test_two_pedestrians_exactly_the_collision_distance_apart_collide():
    """Col-I counts a distance of exactly ``COLLISION_M`` as a collision (within, as the
    pairing's ``d2 <= r^2``), one a little over it as none; the rates keep the inputs'
    dtype."""
    T = 3
    gap = np.float32(me.COLLISION_M)
    a = np.zeros((1, 1, T, 2, 2), np.float32)  # [K, B, T, N, 2]: two standing still
    a[..., 1, 0] = gap
    b = a.copy()
    b[..., 1, 0] = np.nextafter(gap, np.float32(1.0))
    gt, mask = a[0], np.ones((1, 2), np.float32)
    np.testing.assert_array_equal(np.asarray(me.col1(*_j(a, gt, mask))), [[1.0, 1.0]])
    np.testing.assert_array_equal(np.asarray(me.col1(*_j(b, gt, mask))), [[0.0, 0.0]])
    half = [jnp.asarray(x, jnp.float16) for x in (a, gt, mask)]
    assert me.col1(*half).dtype == jnp.float16
