"""The Predictor refuses bad input with a UserError that says what is wrong, before any
compilation (issue 53: its input errors were untested)."""

import numpy as np
import pytest

from kagt_jax import Predictor
from kagt_jax.errors import UserError


@pytest.fixture(scope="module")
def kagt():
    return Predictor.from_spec("kagt:hotel")


def _obs(n=3):
    return np.cumsum(np.full((n, 8, 2), 0.4, np.float32), axis=1)


@pytest.mark.parametrize("shape", [(3, 8, 3), (8, 2), (1, 3, 8, 2), (3, 0, 2)])
def test_a_wrong_shape_is_named(kagt, shape):
    with pytest.raises(UserError, match=r"observed must be \[N, T, 2\] \(T >= 1 steps, the "
                                        r"last 8 used; got \("):
        kagt.predict(np.zeros(shape, np.float32))


@pytest.mark.parametrize("bad", [np.inf, -np.inf])
def test_infinite_positions_are_refused(kagt, bad):
    obs = _obs()
    obs[1, 4, 0] = bad
    with pytest.raises(UserError, match=r"infinite values \(NaN marks a position not seen\)"):
        kagt.predict(obs)
    with pytest.raises(UserError, match="NaN or infinite"):  # predict_batch takes no NaN
        kagt.predict_batch(obs[None])


@pytest.mark.parametrize("samples", [0, -1])
def test_samples_must_be_positive(kagt, samples):
    with pytest.raises(UserError, match=f"samples must be >= 1 \\(got {samples}\\)"):
        kagt.predict(_obs(), samples=samples)


def test_a_mask_of_the_wrong_shape_is_named(kagt):
    with pytest.raises(UserError, match=r"mask must be \[B, N\] = \(2, 3\) \(got \(2, 4\)\)"):
        kagt.predict_batch(np.stack([_obs(), _obs()]), mask=np.ones((2, 4)))
    with pytest.raises(UserError, match=r"observed must be \[B, N, 8, 2\]"):
        kagt.predict_batch(_obs())


def test_a_learned_set_cannot_give_more_samples_than_it_has():
    p = Predictor.from_spec("kagt_plus:hotel")
    with pytest.raises(UserError, match="has 20 samples \\(asked for 21\\)"):
        p.predict(_obs(), samples=21)


def test_after_warmup_no_prediction_compiles():
    import jax

    p = Predictor.from_spec("kagt:hotel")
    assert p.warmup(20, samples=5) == [4, 8, 16, 32]
    events = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, secs, **kw: events.append(name) if "compile" in name else None)
    for n in (1, 3, 7, 9, 20):
        out = p.predict(_obs(n) + np.arange(n)[:, None, None], samples=5)
        assert out.samples.shape == (5, n, 12, 2)
    assert events == []
    p.predict(_obs(40), samples=5)  # beyond the warmed sizes: it compiles, and is seen to
    assert events
    with pytest.raises(UserError, match="max_pedestrians"):
        p.warmup(0)
