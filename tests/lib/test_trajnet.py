"""TrajNet++ .ndjson files (issue 21): read as windows, the round trip from text files,
malformed lines, and predictions written as TrajNet++ records."""

import json
import math

import numpy as np
import pytest

from kagt_jax.data import DataError, load_files, resolve_data_root
from kagt_jax.data.trajnet import read_ndjson, scene_members, text_to_ndjson
from kagt_jax.evaluation.evaluate import evaluate
from kagt_jax.model.weights import released_source


@pytest.fixture(scope="module")
def hotel(tmp_path_factory):
    src = sorted((resolve_data_root() / "hotel" / "test").glob("*.txt"))[0]
    out = tmp_path_factory.mktemp("tn") / "hotel.ndjson"
    return src, out, text_to_ndjson(src, out)


def test_text_to_ndjson_round_trip_gives_the_same_windows_and_numbers(hotel):
    src, nd, scenes = hotel
    a = load_files([src], "a", use_cache=False)
    b = load_files([nd], "b", use_cache=False)
    assert scenes == a.num_windows == b.num_windows
    for k in ("pos", "rel", "mask", "n"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    np.testing.assert_array_equal(b.start_frame, np.arange(scenes))  # scene ordinals
    name, model = released_source("social-stgcnn:zara1")
    src = {"cv": "cv", name: model}
    ra, rb = (evaluate(src, splits={"x": s}, samples=5)["models"] for s in (a, b))
    for m in src:
        for k, v in ra[m]["scenes"]["x"].items():
            w = rb[m]["scenes"]["x"][k]
            assert v == w or (math.isnan(v) and math.isnan(w)), (m, k)


def _write(path, lines):
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")


def test_a_21_frame_scene_drops_its_first_frame_and_gapped_neighbours(tmp_path):
    f = tmp_path / "s.ndjson"
    tracks = []
    for t in range(21):
        tracks.append({"track": {"f": 10 * t, "p": 7, "x": 0.4 * t, "y": 0.0}})
        if t != 5:  # a gap: left out of the window
            tracks.append({"track": {"f": 10 * t, "p": 3, "x": 0.4 * t, "y": 2.0}})
        tracks.append({"track": {"f": 10 * t, "p": 9, "x": -0.3 * t, "y": 1.0}})
    _write(f, [*tracks, {"scene": {"id": 42, "p": 7, "s": 0, "e": 200, "fps": 2.5,
                                   "tag": [3, []]}}])
    rows, scenes = read_ndjson(f)
    fr, members, pos = scene_members(rows, scenes[0])
    assert fr[0] == 10 and len(fr) == 20  # the first of the 21 frames is dropped
    assert members.tolist() == [7, 9]  # the primary first; 3 has a gap
    sp = load_files([f], "s", use_cache=False)
    assert sp.num_windows == 1 and int(sp.n[0]) == 2
    np.testing.assert_allclose(sp.world(0)[:, 0, 0], 0.4 * np.arange(1, 21), atol=1e-5)


def test_scenes_that_give_no_window_are_counted_named_and_an_empty_file_refused(tmp_path):
    """Issue 35: a scene whose primary names no full track is counted by reason in the data
    report and the data line, with a warning that names it; a file of such scenes only is an
    error that names the file."""
    from kagt_jax.data.report import summary_line

    tracks = [{"track": {"f": 10 * t, "p": p, "x": 0.4 * t, "y": float(p)}}
              for t in range(20) for p in (1, 2)]
    good = {"scene": {"id": 0, "p": 1, "s": 0, "e": 190}}
    bad = {"scene": {"id": 5, "p": 99, "s": 0, "e": 190}}  # no track 99
    short = {"scene": {"id": 6, "p": 1, "s": 0, "e": 50}}
    f = tmp_path / "mixed.ndjson"
    _write(f, [*tracks, good, bad, short])
    sp = load_files([f], "mixed", use_cache=False)
    assert sp.num_windows == 1
    t = sp.report["total"]
    assert t["scenes"] == 3 and t["dropped_scenes"] == {"short": 1, "primary": 1}
    line = summary_line(sp.report)
    assert "3 scenes: 1 used, 2 not used (short 1, primary 1)" in line
    assert any("scene 5" in w and "primary pedestrian" in w for w in sp.report["warnings"])
    only_bad = tmp_path / "bad.ndjson"
    _write(only_bad, [*tracks, bad])
    with pytest.raises(DataError, match=r"bad\.ndjson: none of its 1 scenes gives a window "
                                        r"\(primary 1\); the first, scene 5"):
        load_files([only_bad], "bad", use_cache=False)


@pytest.mark.parametrize("line, msg", [
    ('{"track": {"f": 0, "p": 1, "x": 1.0}}', r":2: a track needs f, p, x and y"),
    ('{"track": {"f": 0, "p": 1, "x": "a", "y": 0}}', r":2: track x must be a number"),
    ('not json', r":2: not a JSON object"),
    ('{"scene": {"id": 1, "p": 1, "s": 10, "e": 0}}', r":2: scene 1 ends"),
])
def test_malformed_ndjson_names_file_and_line(tmp_path, line, msg):
    f = tmp_path / "bad.ndjson"
    f.write_text('{"track": {"f": 0, "p": 1, "x": 0.0, "y": 0.0}}\n' + line + "\n")
    with pytest.raises(DataError, match=r"bad\.ndjson" + msg):
        read_ndjson(f)


def test_predict_writes_trajnet_prediction_records(hotel, tmp_path):
    from kagt_jax.commands.predict import main

    _, nd, scenes = hotel
    out = tmp_path / "pred.ndjson"
    assert main(["--weights", "social-stgcnn:hotel", "--file", str(nd), "--trajnet-out",
                 str(out), "--samples", "2"]) == 0
    recs = [json.loads(x) for x in out.read_text().splitlines()]
    sc = [r["scene"] for r in recs if "scene" in r]
    tr = [r["track"] for r in recs if "track" in r]
    assert len(sc) == scenes
    split = load_files([nd], "b", use_cache=False)
    assert len(tr) == 2 * 12 * split.num_peds
    assert {t["prediction_number"] for t in tr} == {0, 1}
    first = [t for t in tr if t["scene_id"] == sc[0]["id"] and t["prediction_number"] == 0]
    assert first[0]["p"] == sc[0]["p"]  # the primary first
    rows, _ = read_ndjson(nd)
    frames = np.unique(rows[:, 0])
    assert first[0]["f"] == frames[list(frames).index(sc[0]["s"]) + 8]  # the 9th frame


def test_prediction_records_count_the_scenes_they_cannot_predict(tmp_path):
    from kagt_jax.data.trajnet import prediction_records

    tracks = [{"track": {"f": 10 * t, "p": p, "x": 0.4 * t, "y": float(p)}}
              for t in range(20) for p in (1, 2)]
    f = tmp_path / "two.ndjson"
    _write(f, [*tracks, {"scene": {"id": 0, "p": 1, "s": 0, "e": 190}},
               {"scene": {"id": 8, "p": 99, "s": 0, "e": 190}}])
    said = []
    lines = prediction_records(f, lambda obs, k: np.zeros((2, len(obs), 12, 2)),
                               report=said.append)
    assert sum(1 for x in lines if x.startswith('{"scene"')) == 1
    assert len(said) == 1 and "1 of its 2 scenes not predicted (primary 1)" in said[0]
    assert "scene 8" in said[0]
