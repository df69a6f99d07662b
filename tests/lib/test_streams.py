"""Named random streams (``kagt_jax.model.rng.stream``): every use of randomness of one seed
draws from a key of its own, and none of them is another's.

Before the streams had names, ``seed_keys(0)`` (a ``split`` of ``PRNGKey(0)``) was
``(scene_key(0, "eth"), scene_key(0, "hotel"))``: a seed-0 model's init key was ETH's
evaluation key, and window ``w``'s sampling noise that of training step ``w``."""

import importlib

import jax
import numpy as np
import pytest

from kagt_jax.config import SCENES
from kagt_jax.evaluation import calibration
from kagt_jax.model.rng import STREAMS, stream
from kagt_jax.training.augment import AUGMENT_STREAM
from kagt_jax.training.steps import seed_keys

ev = importlib.import_module("kagt_jax.evaluation.evaluate")  # the package re-exports a function


def _data(key) -> tuple:
    return tuple(np.asarray(jax.random.key_data(key)).ravel().tolist())


def _captured_key(monkeypatch, module, call) -> tuple:
    """The key that ``call()`` hands to ``module.evaluate_split`` (the first call's)."""
    seen = []

    class Stop(Exception):
        pass

    def fake(source, split, samples=20, key=None, *a, **kw):
        seen.append(key)
        raise Stop

    monkeypatch.setattr(module, "evaluate_split", fake)
    with pytest.raises(Stop):
        call()
    return _data(seen[0])


def test_every_named_stream_and_its_descendants_are_distinct(monkeypatch):
    keys: dict[tuple, str] = {}

    def add(k, what):
        d = _data(k)
        assert d not in keys, f"{what} draws from the key of {keys[d]}"
        keys[d] = what

    for seed in range(3):
        init, loss = seed_keys(seed)
        add(init, f"init {seed}")
        add(loss, f"loss root {seed}")
        for step in range(64):
            sk = jax.random.fold_in(loss, step)  # training.steps: the step's key
            add(sk, f"step {step} of seed {seed}")
            add(jax.random.fold_in(sk, AUGMENT_STREAM), f"augmentation {step}/{seed}")
            for ci in range(3):  # training.packed / make_micro: micro-batch ci
                add(jax.random.fold_in(sk, ci), f"micro {ci} of step {step}/{seed}")
        for scene in SCENES:
            sc = ev.scene_key(seed, scene)
            add(sc, f"evaluation {scene}/{seed}")
            add(jax.random.fold_in(sc, ev.KDE_FOLD), f"KDE {scene}/{seed}")
            for w in range(64):  # model.sampling: window w, pedestrian j
                kw = jax.random.fold_in(sc, w)
                add(kw, f"window {w} of {scene}/{seed}")
                for j in range(3):
                    add(jax.random.fold_in(kw, j), f"pedestrian {j} of {w}, {scene}/{seed}")
        for name in ("calibration", "set_fit", "set_copies", "set_finetune", "predict"):
            add(stream(seed, name), f"{name} {seed}")
    assert set(STREAMS) >= {"init", "loss", "evaluation", "calibration", "set_fit",
                            "set_copies", "predict"}


def test_the_library_draws_from_the_named_streams(monkeypatch):
    """The calibration and the sampled-CV choice on validation draw from ``calibration``,
    none of them from an evaluation key."""
    got = _captured_key(monkeypatch, calibration,
                        lambda: calibration.calibrate(None, None, None, seed=3))
    assert got == _data(stream(3, "calibration"))
    got = _captured_key(monkeypatch, ev, lambda: ev.tune_sampled_cv(None, seed=3))
    assert got == _data(stream(3, "calibration"))
    assert got not in {_data(ev.scene_key(3, s)) for s in SCENES}
    assert _data(seed_keys(3)[0]) == _data(stream(3, "init"))
    assert _data(seed_keys(3)[1]) == _data(stream(3, "loss"))


def test_keys_are_typed_and_streams_by_name():
    k = stream(0, "init")
    assert jax.dtypes.issubdtype(k.dtype, jax.dtypes.prng_key)
    with pytest.raises(KeyError, match="unknown random stream"):
        stream(0, "nonsense")


def test_legacy_scene_keys_reproduce_results_recorded_before_the_streams():
    """``result.json`` files without ``streams`` were drawn with ``fold_in(PRNGKey(seed),
    scene index)``; ``scene_key(..., streams=1)`` gives them back, the default does not."""
    legacy = jax.random.fold_in(jax.random.PRNGKey(2), SCENES.index("zara1"))
    assert _data(ev.scene_key(2, "zara1", streams=1)) == _data(legacy)
    assert _data(ev.scene_key(2, "zara1")) != _data(legacy)
    with pytest.raises(ValueError, match="random-stream version"):
        ev.scene_key(2, "zara1", streams=7)
