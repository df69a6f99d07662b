"""Histories as a robot has them (issue 54): any length, NaN where a pedestrian was not seen;
each pedestrian gets a status, the ones that cannot be forecast get NaN and leave the others'
forecasts as they would be without them."""

import numpy as np
import pytest

from kagt_jax import Predictor
from kagt_jax.errors import UserError
from kagt_jax.evaluation.histories import STATUSES, prepare


def _walk(n, t=8, v=(0.4, 0.1)):
    base = np.arange(n)[:, None, None] * np.array([0.0, 1.5])
    return base + np.arange(1, t + 1)[None, :, None] * np.array(v)


def test_statuses_and_the_backward_constant_velocity_fill():
    obs = _walk(6, 8)
    obs[1, :5] = np.nan  # a newcomer seen 3 times
    obs[2, :7] = np.nan  # seen once
    obs[3, -1] = np.nan  # lost at the last step
    obs[4, 3] = np.nan  # a hole in its history
    obs[5, :6] = np.nan  # seen twice: the least a forecast needs
    filled, ok, status = prepare(obs, 8)
    assert list(status) == ["ok", "padded", "too_short", "not_seen", "gap", "padded"]
    assert set(status) <= set(STATUSES)
    assert list(ok) == [True, True, False, False, False, True]
    # a walker at constant velocity is filled back to exactly where it was
    np.testing.assert_allclose(filled[1], _walk(6)[1], atol=1e-12)
    np.testing.assert_allclose(filled[5], _walk(6)[5], atol=1e-12)
    assert np.all(filled[~ok] == 0)
    rep, _, _ = prepare(obs, 8, pad="repeat")
    np.testing.assert_array_equal(rep[1, :5], np.repeat(obs[1, 5:6], 5, axis=0))


def test_longer_and_shorter_histories_use_the_last_steps():
    long = _walk(2, 12)
    f, ok, st = prepare(long, 8)
    np.testing.assert_array_equal(f, long[:, 4:])
    short, ok, st = prepare(_walk(2, 3), 8)
    assert list(st) == ["padded", "padded"] and short.shape == (2, 8, 2)
    with pytest.raises(UserError, match="unknown pad 'zero'"):
        prepare(long, 8, pad="zero")


@pytest.mark.parametrize("spec", ["kagt:hotel", "kagt_plus:hotel"])
def test_one_bad_track_costs_the_others_nothing(spec):
    p = Predictor.from_spec(spec)
    good = _walk(3)
    ref = p.predict(good, samples=5)
    assert list(ref.status) == ["ok"] * 3
    obs = np.concatenate([good, _walk(1) + 40.0], axis=0)
    obs[3, 2] = np.nan  # a fourth pedestrian with a hole: left out of the graph
    out = p.predict(obs, samples=5)
    assert list(out.status) == ["ok", "ok", "ok", "gap"]
    assert np.isnan(out.samples[:, 3]).all() and np.isnan(out.mean[3]).all()
    assert np.isnan(out.sigma[3]).all() and np.isnan(out.rho[3]).all()
    np.testing.assert_allclose(out.samples[:, :3], ref.samples, atol=1e-5)
    np.testing.assert_allclose(out.mean[:3], ref.mean, atol=1e-5)
    # a newcomer seen twice is forecast, and the JSON says how
    obs[3] = np.nan
    obs[3, -2:] = good[0, -2:] + [0.0, 3.0]
    out = p.predict(obs, samples=5)
    assert out.status[3] == "padded" and np.isfinite(out.samples).all()
    assert out.to_dict()["status"] == ["ok", "ok", "ok", "padded"]


@pytest.mark.parametrize("spec", ["kagt:zara1", "kagt_plus:zara1", "base:zara1",
                                  "social-stgcnn:zara1"])
def test_the_input_order_changes_nothing(spec):
    # a real crowd: the zara1 test window with the most pedestrians
    from kagt_jax.data import load_split

    split = load_split("zara1", "test")
    w = int(np.argmax(split.n))
    obs = split.world(w).transpose(1, 0, 2)[:, :8]  # [n, 8, 2]
    p = Predictor.from_spec(spec)
    ref = p.predict(obs, samples=20)
    perm = np.random.default_rng(0).permutation(len(obs))
    out = p.predict(obs[perm], samples=20)
    np.testing.assert_allclose(out.samples, ref.samples[:, perm], atol=1e-5)
    np.testing.assert_allclose(out.mean, ref.mean[perm], atol=1e-5)
    np.testing.assert_allclose(out.sigma, ref.sigma[perm], atol=1e-6)
    # the caller's order, as bin/eval.py scores a window, does depend on it (the premise)
    given = p.predict(obs[perm], samples=20, order="given")
    assert np.abs(given.mean - ref.mean[perm]).max() > 1e-3


def test_planner_outputs_times_and_the_samples_own_spread():
    p = Predictor.from_spec("kagt_plus:hotel")
    out = p.predict(_walk(3), samples=20)
    np.testing.assert_allclose(out.times, 0.4 * np.arange(1, 13))
    assert out.spread.shape == (3, 12, 2)
    np.testing.assert_allclose(out.spread[1, 11], out.samples[:, 1, 11].std(0))
    # the set's own spread grows with the horizon (its samples fan out)
    assert (out.spread[:, -1].sum(-1) > out.spread[:, 0].sum(-1)).all()
    d = out.to_dict()
    assert len(d["times"]) == 12 and np.array(d["spread"]).shape == (3, 12, 2)


def test_ten_hertz_input_is_resampled_to_the_models_steps():
    from kagt_jax.evaluation.histories import resample

    # a walker at 1.3 m/s seen at 10 Hz for 2.8 s (29 positions) is the 0.4 s walk
    t = np.arange(-28, 1) * 0.1
    walk = np.stack([1.3 * t, 0.2 * t], -1)[None]
    r = resample(walk, 0.1)
    assert r.shape == (1, 8, 2)
    np.testing.assert_allclose(r[0], np.stack([1.3, 0.2]) * (np.arange(-7, 1) * 0.4)[:, None],
                               atol=1e-12)
    # a newcomer seen for 0.5 s: only the steps inside what was seen
    part = walk.copy()
    part[0, :-6] = np.nan
    r = resample(part, 0.1)
    assert np.isnan(r[0, :6]).all() and np.isfinite(r[0, 6:]).all()
    with pytest.raises(UserError, match="dt must be > 0"):
        resample(walk, 0.0)
    p = Predictor.from_spec("kagt_plus:hotel")
    tracks = np.concatenate([walk, walk + [0.0, 3.0]])
    at_10hz = p.predict(tracks, samples=5, dt=0.1)
    at_model = p.predict(resample(tracks, 0.1), samples=5)
    np.testing.assert_array_equal(at_10hz.samples, at_model.samples)
    assert list(at_10hz.status) == ["ok", "ok"]
    # read as 2.5 Hz the same walker would be forecast four times slower
    slow = p.predict(tracks[:, -8:], samples=5)
    speed = lambda o: np.linalg.norm(o.mean[:, -1] - o.mean[:, 0], axis=-1) / (11 * 0.4)
    assert (speed(at_10hz) > 2 * speed(slow)).all()
