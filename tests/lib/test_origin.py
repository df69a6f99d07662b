"""No number depends on where a file puts its origin (issue 33, item 2).

The same walkers 1e4 m away (a valid input: a map frame, a UTM easting) must give the same
metrics: positions are held relative to a per-window origin formed in float64 when a file is
read (``Split.origin``), and the ``Predictor`` does the same with its caller's positions.
Before, hotel shifted by -100 m moved the released weights' TCC from 0.323 to 0.297 and
constant velocity's Col-II from 0.0418 to 0.0427: float32 keeps 1e-6 m near the origin and
1 mm at 1e4 m.
"""

import jax
import numpy as np
import pytest

from kagt_jax.data import load_files
from kagt_jax.data.readers import parse_trajectory_text
from kagt_jax.evaluation.evaluate import SampledCV, evaluate_split
from kagt_jax.evaluation.predict import Predictor
from kagt_jax.evaluation.sources import pretrained_source
from kagt_jax.model.weights import released_source

SHIFT = np.array([1e4, -1e4])  # metres
UTM = np.array([532000.0, 5.2e6])  # where a UTM zone puts a scene (the bound is 1e7 m)


def _shifted(tmp_path_factory, data_root, shift):
    """``(split, split_shifted)``: hotel's test file as it is and moved by ``shift``."""
    src = data_root / "hotel" / "test" / "biwi_hotel.txt"
    rows = parse_trajectory_text(src.read_text(), str(src))
    moved = rows.copy()
    moved[:, 2:] += shift
    path = tmp_path_factory.mktemp("shifted") / "biwi_hotel.txt"
    path.write_text("".join(f"{f:.1f}\t{p:.1f}\t{x:.4f}\t{y:.4f}\n" for f, p, x, y in moved))
    return load_files([src], "hotel/test"), load_files([path], "hotel/test")


@pytest.fixture(scope="module")
def hotel_pair(tmp_path_factory, data_root):
    return _shifted(tmp_path_factory, data_root, SHIFT)


@pytest.mark.parametrize("shift", [SHIFT, UTM], ids=["1e4", "utm"])
def test_windows_are_held_about_their_own_origin(tmp_path_factory, data_root, shift):
    a, b = _shifted(tmp_path_factory, data_root, shift)
    assert a.num_windows == b.num_windows
    np.testing.assert_array_equal(a.n, b.n)
    assert a.origin.dtype == np.float64 and a.origin.shape == (a.num_windows, 2)
    np.testing.assert_allclose(b.origin - a.origin, np.broadcast_to(shift, a.origin.shape),
                               rtol=0, atol=1e-8)
    # The local positions agree to float32 rounding, and stay near zero.
    np.testing.assert_allclose(a.pos, b.pos, rtol=0, atol=1e-5)
    # Displacements are float64 differences: at 5e6 m those carry 1e-9 m of rounding, which
    # flips the last bit of a few float32 values.
    np.testing.assert_allclose(a.rel, b.rel, rtol=0, atol=1e-8)
    assert np.abs(a.pos).max() < 100
    # The file's own frame comes back in float64.
    w = int(np.argmax(a.n))
    np.testing.assert_allclose(b.world(w) - a.world(w), np.broadcast_to(shift, a.world(w).shape),
                               rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ["social-stgcnn", "kagt_plus", "linear", "cv", "sampled_cv",
                                  "social-stgcnn@utm"])
def test_every_metric_is_independent_of_the_origin(tmp_path_factory, data_root, hotel_pair,
                                                   name):
    """``@utm``: 5.2e6 m out, where a float64 step carries 1e-9 m of representation error and
    Social-STGCNN's kernel would turn it into a 1e7 weight (``loading.displacements``)."""
    a, b = hotel_pair
    if name.endswith("@utm"):
        name = name[:-4]
        a, b = _shifted(tmp_path_factory, data_root, UTM)
    if name == "social-stgcnn":
        source = released_source("social-stgcnn")[1]
    elif name == "kagt_plus":  # the learned sample set reads positions (nearest neighbours)
        source = pretrained_source("kagt_plus")[1]
    elif name == "sampled_cv":
        source = SampledCV((0.1, 0.05))
    else:
        source = name
    kw = dict(scene="hotel", kde_samples=64)
    got = evaluate_split(source, b, **kw)
    want = evaluate_split(source, a, **kw)
    assert set(got) == set(want)
    for k in want:
        if k == "category":
            np.testing.assert_array_equal(got[k], want[k])
        else:
            np.testing.assert_allclose(got[k], want[k], rtol=0, atol=1e-5, err_msg=f"{name} {k}")


@pytest.mark.parametrize("shift", [SHIFT, UTM], ids=["1e4", "utm"])
def test_predictor_answers_in_the_callers_frame(hotel_pair, shift):
    a, _ = hotel_pair
    p = Predictor.from_released("hotel")
    w = int(np.argmax(a.n))
    obs = a.world(w).transpose(1, 0, 2)[:, :8]  # [N, 8, 2]
    key = jax.random.PRNGKey(3)
    here, there = p.predict(obs, 20, key), p.predict(obs + shift, 20, key)
    assert there.samples.dtype == np.float64
    np.testing.assert_allclose(there.samples - shift, here.samples, rtol=0, atol=1e-5)
    np.testing.assert_allclose(there.mean - shift, here.mean, rtol=0, atol=1e-5)
    np.testing.assert_allclose(there.sigma, here.sigma, rtol=0, atol=1e-6)
    # The futures start where the caller's pedestrians are.
    step = np.linalg.norm(here.mean[:, 0] - obs[:, -1], axis=-1)
    assert step.max() < 2.0
