"""The fan of K constant-velocity tracks (``baselines.cv_fan``; issue 49, item 3): its grid,
its tracks against a hand computation, and the choice of its spreads on a val split."""

import numpy as np

from kagt_jax.data.split import Split
from kagt_jax.evaluation.baselines import constant_velocity, cv_fan, fan_grid
from kagt_jax.evaluation.evaluate import CVFan, evaluate_split, tune_cv_fan


def test_the_grid_is_five_headings_by_four_speeds_nearest_cv_first():
    th, sc = (np.asarray(x) for x in fan_grid(20, 0.4, 0.25))
    assert sorted({round(float(t), 4) for t in th}) == [-0.4, -0.2, 0.0, 0.2, 0.4]
    assert sorted({round(float(s), 4) for s in sc}) == [0.5, 0.75, 1.0, 1.25]
    assert len({(round(float(t), 4), round(float(s), 4)) for t, s in zip(th, sc, strict=True)}) \
        == 20
    assert (th[0], sc[0]) == (0.0, 1.0)  # sample 0: plain constant velocity
    assert fan_grid(1, 0.4, 0.25)[1].tolist() == [1.0]


def test_the_tracks_turn_and_scale_the_last_step():
    rng = np.random.default_rng(0)
    obs = np.cumsum(rng.normal(0.3, 0.1, (2, 8, 3, 2)), axis=1).astype(np.float32)
    got = np.asarray(cv_fan(obs, 20, 12, 0.4, 0.25))  # [20, B, 12, N, 2]
    np.testing.assert_allclose(got[0], np.asarray(constant_velocity(obs, 12)), atol=1e-5)
    th, sc = (np.asarray(x, np.float64) for x in fan_grid(20, 0.4, 0.25))
    v = (obs[:, -1] - obs[:, -2]).astype(np.float64)  # [B, N, 2]
    k = 7
    rot = np.array([[np.cos(th[k]), -np.sin(th[k])], [np.sin(th[k]), np.cos(th[k])]])
    want = obs[:, -1][:, None] + np.arange(1, 13)[None, :, None, None] * \
        (sc[k] * v @ rot.T)[:, None]
    np.testing.assert_allclose(got[k], want, atol=1e-4)


def _walkers(turn: float, speed: float, W: int = 6) -> Split:
    """Windows of 2 walkers that turn by ``turn`` and change speed by ``speed`` at the last
    observed frame, then walk straight."""
    rng = np.random.default_rng(1)
    pos = np.zeros((W, 20, 2, 2), np.float32)
    for w in range(W):
        for j in range(2):
            a = rng.uniform(0, 2 * np.pi)
            v = 0.5 * np.array([np.cos(a), np.sin(a)])
            r = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
            steps = [v] * 8 + [speed * r @ v] * 12
            pos[w, :, j] = np.cumsum(steps, axis=0) - steps[0] + 3.0 * j
    rel = np.zeros_like(pos)
    rel[:, 1:] = pos[:, 1:] - pos[:, :-1]
    mask = np.ones((W, 2), np.float32)
    return Split("walk", pos, rel, mask, np.full(W, 2, np.int32), np.zeros(W, np.int32),
                 np.arange(W, dtype=np.int32), ("walk.txt",))


def test_a_walker_on_a_fan_track_has_no_error_and_tuning_finds_the_fan():
    split = _walkers(0.2, 0.8)  # heading 0.4 / 2, speed 1 - 0.2: on the fan (0.4, 0.2)
    got = evaluate_split(CVFan((0.4, 0.2)), split, 20, None, metrics=())
    np.testing.assert_allclose(got["ade"], 0.0, atol=1e-4)
    np.testing.assert_allclose(got["fde"], 0.0, atol=1e-4)
    far = evaluate_split(CVFan((0.6, 0.35)), split, 20, None, metrics=())
    assert far["ade"].mean() > 0.05
    t = tune_cv_fan(split, 20)  # the fans that hold the walk exactly: H 0.2 or 0.4, S 0.1 or 0.2
    assert t["heading_max"] in (0.2, 0.4) and t["speed_step"] in (0.1, 0.2) and t["ade"] < 1e-3
