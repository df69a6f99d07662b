"""Issue 54, planner-ready inputs and outputs: the caller's ids key the random streams and come
back with the outputs, a joint-scene view, and a file's moment that drops nothing silently."""

import numpy as np
import pytest

from kagt_jax import Predictor
from kagt_jax.errors import UserError
from kagt_jax.evaluation.moments import scene_moment


def _walk(n, t=8, v=(0.4, 0.1), dy=1.5, x0=0.0):
    base = np.arange(n)[:, None, None] * np.array([0.0, dy]) + [x0, 0.0]
    return base + np.arange(1, t + 1)[None, :, None] * np.array(v)


def _first_noise(p, obs):
    """Each pedestrian's standard-normal x draw of its first step, ``[K, N]``: the sample's
    first displacement less the Gaussian's mean, over its sigma."""
    dx = p.samples[:, :, 0, 0] - obs[None, :, -1, 0]
    return (dx - p.mu[None, :, 0, 0]) / p.sigma[None, :, 0, 0]


@pytest.fixture(scope="module")
def kagt():
    return Predictor.from_spec("kagt:zara1")


def test_a_pedestrian_keeps_its_stream_when_a_newcomer_takes_the_first_place(kagt):
    two = _walk(2, x0=5.0)
    three = np.concatenate([_walk(1, x0=-20.0), two])  # sorted first by its last x
    z = {}
    for label, obs, ids in (("a", two, [4, 9]), ("b", three, [30, 4, 9])):
        p = kagt.predict(obs, samples=6, ids=ids)
        z[label] = _first_noise(p, obs)
        assert list(p.ids) == ids and p.to_dict()["ids"] == ids
    np.testing.assert_allclose(z["b"][:, 1:], z["a"], atol=1e-4)
    # without ids the stream is the place in the canonical order: the newcomer takes slot 0
    # and the others' draws move
    a = _first_noise(kagt.predict(two, samples=6), two)
    b = _first_noise(kagt.predict(three, samples=6), three)[:, 1:]
    assert np.abs(a - b).max() > 0.1


def test_ids_order_free_and_checked(kagt):
    obs = _walk(4)
    ref = kagt.predict(obs, samples=5, ids=[7, 3, 11, 0])
    perm = [2, 0, 3, 1]
    out = kagt.predict(obs[perm], samples=5, ids=np.array([7, 3, 11, 0])[perm])
    np.testing.assert_allclose(out.samples, ref.samples[:, perm], atol=1e-5)
    assert list(out.ids) == [11, 7, 0, 3]
    assert out.joint.shape == (5, 12, 4, 2)
    np.testing.assert_array_equal(out.joint[2, :, 1], out.samples[2, 1])
    for bad, msg in (([1, 1, 2, 3], "unique"), ([1, 2, 3], r"one per pedestrian"),
                     ([0, 1, 2, -4], r"\[0, 2\*\*31\)"), ([0, 1.5, 2, 3], "whole numbers")):
        with pytest.raises(UserError, match=msg):
            kagt.predict(obs, samples=5, ids=bad)


def _rows():
    """Pedestrian 1: every frame 0..70 and on; 2: frames 40..70 (a newcomer seen 4 times);
    3: only frame 70; 4: frame 30 twice and frame 40 missing (the old KeyError)."""
    r = [(f, 1, f / 10, 0.0) for f in range(0, 200, 10)]
    r += [(f, 2, f / 10, 2.0) for f in range(40, 200, 10)]
    r += [(70, 3, 3.0, 3.0)]
    r += [(f, 4, f / 10, 4.0) for f in range(0, 80, 10) if f != 40] + [(30, 4, 3.05, 4.0)]
    return np.array(r, float)


def test_a_moment_names_what_it_leaves_out_and_keeps_newcomers_on_request():
    strict = scene_moment(_rows(), 70.0)
    assert list(strict.ids) == [1.0]
    assert strict.dropped == {2.0: "seen at 4 of the 8 observed frames",
                              3.0: "seen at 1 of the 8 observed frames",
                              4.0: "2 rows at frame 30"}
    m = scene_moment(_rows(), 70.0, min_seen=2)
    assert list(m.ids) == [1.0, 2.0] and list(m.seen) == [8, 4]
    assert np.isnan(m.observed[1, :4]).all() and np.isfinite(m.observed[1, 4:]).all()
    assert np.isfinite(m.ground_truth).all()
    p = Predictor.from_spec("kagt:zara1").predict(m.observed, samples=3)
    assert list(p.status) == ["ok", "padded"] and np.isfinite(p.samples).all()
    with pytest.raises(UserError, match="min_seen must be in 1..8"):
        scene_moment(_rows(), 70.0, min_seen=0)
    with pytest.raises(UserError, match=r"no pedestrian .* 8 frames 0..70 \(3 dropped"):
        scene_moment(_rows()[_rows()[:, 1] != 1], 70.0)


def test_the_cli_keeps_newcomers_with_min_seen_and_says_who_is_left_out(tmp_path, capsys):
    import json

    from kagt_jax.commands.predict import main

    f = tmp_path / "t.txt"
    rows = _rows()
    np.savetxt(f, rows[:-1], fmt="%g")  # the reader refuses a repeated row (file and line)
    out = tmp_path / "p.json"
    assert main(["--weights", "kagt:zara1", "--file", str(f), "--frame", "70", "--samples",
                 "3", "--min-seen", "2", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "pedestrian 3 left out (seen at 1 of the 8" in err
    assert "pedestrian 4 not forecast (gap)" in err  # frame 40 missing: a hole
    doc = json.loads(out.read_text())
    assert doc["pedestrians"] == [1.0, 2.0, 4.0] and doc["status"] == ["ok", "padded", "gap"]
    assert doc["samples"][0][2][0] == [None, None]  # not forecast: null, not NaN
    assert doc["observed"][1][0] == [None, None] and doc["dropped"]["3"].startswith("seen at 1")


@pytest.mark.parametrize("spec", ["kagt:zara1", "kagt_plus:zara1"])
def test_someone_beyond_the_radius_changes_nothing(spec):
    """With ``radius``, a pedestrian 100 m away is its own scene: the others' forecasts are
    those of the scene without it, and its own is its forecast alone; without a radius it
    moves them (the premise). One group is the call without a radius."""
    p = Predictor.from_spec(spec)
    near = _walk(3)
    far = _walk(1, x0=100.0)
    both = np.concatenate([near, far])
    ids = [5, 6, 7, 8]
    ref = p.predict(near, samples=6, ids=ids[:3])
    alone = p.predict(far, samples=6, ids=ids[3:])
    out = p.predict(both, samples=6, ids=ids, radius=10.0)
    np.testing.assert_allclose(out.samples[:, :3], ref.samples, atol=1e-5)
    np.testing.assert_allclose(out.samples[:, 3:], alone.samples, atol=1e-5)
    np.testing.assert_allclose(out.mean[:3], ref.mean, atol=1e-5)
    whole = p.predict(both, samples=6, ids=ids)
    assert np.abs(whole.mean[:3] - ref.mean).max() > 1e-3
    np.testing.assert_allclose(p.predict(both, samples=6, ids=ids, radius=500.0).samples,
                               whole.samples, atol=1e-6)
    one = p.predict(near, samples=6, radius=500.0)  # no ids: one group, the plain call
    np.testing.assert_array_equal(one.samples, p.predict(near, samples=6).samples)
    first = np.full((2, 8, 2), np.nan)
    first[:, -1] = near[:2, -1]  # two pedestrians seen once: nobody to forecast, NaN for all
    got = p.predict(first, samples=6, radius=10.0)
    assert list(got.status) == ["too_short"] * 2 and np.isnan(got.samples).all()
    with pytest.raises(UserError, match="radius must be > 0"):
        p.predict(near, radius=0.0)


def test_pairing_is_optional_and_only_reorders_each_pedestrians_samples():
    p = Predictor.from_spec("kagt_plus:zara1")  # served paired (rule 5)
    assert p.sample_set[1].assign
    obs = _walk(5, dy=0.6)
    on, off = p.predict(obs, samples=20), p.predict(obs, samples=20, pair=False)
    assert not np.array_equal(on.samples, off.samples)  # the premise: pairing moved some
    for j in range(5):  # the same 20 tracks per pedestrian, sample 0 (the mean) in place
        a = np.sort(on.samples[:, j].reshape(20, -1), axis=0)
        b = np.sort(off.samples[:, j].reshape(20, -1), axis=0)
        np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(on.samples[0], off.samples[0], atol=1e-6)
    np.testing.assert_array_equal(p.predict(obs, samples=20, pair=True).samples, on.samples)


def test_pairing_with_the_nearest_only_is_the_full_pairing_when_they_are_all():
    """``assign_indices(near=M)``: with M = N - 1 the same permutation as the full pairing,
    bit for bit; with fewer, still each pedestrian's own tracks, sample 0 in place; and a
    crowd's far pedestrians do not change a pairing of near ones."""
    import jax
    import jax.numpy as jnp

    from kagt_jax.model.sample_set import assign_indices

    rng = np.random.default_rng(3)
    K, T, N = 8, 12, 7
    start = rng.uniform(-1.5, 1.5, size=(1, 1, 1, N, 2))
    smp = jnp.asarray(start + np.cumsum(rng.normal(size=(K, 1, T, N, 2)) * 0.15, 2), jnp.float32)
    mask = jnp.ones((1, N)).at[0, 5].set(0.0)
    full = assign_indices(smp, mask)
    np.testing.assert_array_equal(assign_indices(smp, mask, near=N - 1), full)
    np.testing.assert_array_equal(assign_indices(smp, mask, near=N + 3), full)
    part = np.asarray(assign_indices(smp, mask, near=2))
    s = np.asarray(smp)
    for j in range(N):
        a = np.sort(part[:, 0, :, j].reshape(K, -1), 0)
        np.testing.assert_array_equal(a, np.sort(s[:, 0, :, j].reshape(K, -1), 0))
    np.testing.assert_array_equal(part[0], s[0])
    assert jax.jit(lambda x: assign_indices(x, mask, near=2))(smp).shape == smp.shape
