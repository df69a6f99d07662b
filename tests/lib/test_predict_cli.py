"""``bin/predict.py --all-frames``: every frame with 8 observed frame ids predicted in one
command, the same numbers as the Predictor at each frame; the help lists the named models;
bad requests stop before any work."""

import numpy as np
import pytest

from kagt_jax import Predictor
from kagt_jax.commands.predict import main, parse_args
from kagt_jax.evaluation.predict import scene_moment
from kagt_jax.evaluation.sources import PRETRAINED


@pytest.fixture(scope="module")
def tracks(tmp_path_factory):
    f = tmp_path_factory.mktemp("tracks") / "two.txt"
    rows = [(10 * t, p, 0.4 * t, 1.5 * p) for t in range(12) for p in (1, 2)]
    rows += [(10 * t, 3, 5.0 - 0.3 * (t - 4), 0.0) for t in range(4, 12)]  # enters at 40
    np.savetxt(f, rows, fmt="%g", delimiter="\t")
    return f


def test_all_frames_csv_matches_the_predictor_frame_by_frame(tracks, tmp_path, capsys):
    out = tmp_path / "p.csv"
    assert main(["--weights", "kagt:zara1", "--file", str(tracks), "--all-frames",
                 "--samples", "3", "--out", str(out)]) == 0
    assert "5 frame(s)" in capsys.readouterr().out  # frames 70 .. 110
    lines = out.read_text().splitlines()
    assert lines[0] == "frame,pedestrian,sample,step,x,y"
    rows = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])
    assert sorted(set(rows[:, 0])) == [70.0, 80.0, 90.0, 100.0, 110.0]
    # frame 110: three pedestrians (the third has 8 frames from 40), 1 mean + 3 samples x 12
    at = rows[rows[:, 0] == 110.0]
    assert sorted(set(at[:, 1])) == [1.0, 2.0, 3.0] and len(at) == 3 * 4 * 12
    assert len(rows[rows[:, 0] == 70.0]) == 2 * 4 * 12
    p = Predictor.from_spec("kagt:zara1")
    m = scene_moment(np.loadtxt(tracks), 110.0, 8, 12)
    import jax

    want = p.predict(m.observed, 3, jax.random.PRNGKey(0), window_id=11)
    for j, pid in enumerate(m.ids):
        mean = at[(at[:, 1] == pid) & (at[:, 2] == -1)][:, 4:]
        np.testing.assert_allclose(mean, want.mean[j], atol=1e-4)
        s2 = at[(at[:, 1] == pid) & (at[:, 2] == 2)][:, 4:]
        np.testing.assert_allclose(s2, want.samples[2, j], atol=1e-4)


def test_all_frames_shows_a_bar_on_a_terminal_only(tracks, tmp_path, monkeypatch):
    """On a terminal a progress bar over the frames; with --quiet (or not on a terminal)
    none; the file written is the same either way."""
    import io
    import sys

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    texts = {}
    for flags in ([], ["--quiet"]):
        err = Terminal()
        monkeypatch.setattr(sys, "stderr", err)
        out = tmp_path / f"p{len(flags)}.csv"
        assert main(["--weights", "kagt:zara1", "--file", str(tracks), "--all-frames",
                     "--samples", "2", "--out", str(out), *flags]) == 0
        texts[len(flags)] = (err.getvalue(), out.read_text())
    assert "predicting" in texts[0][0] and "frame" in texts[0][0]
    assert "predicting" not in texts[1][0]
    assert texts[0][1] == texts[1][1]


def test_requests_that_cannot_work_stop_first(tracks, capsys):
    assert main(["--weights", "kagt:zara1", "--file", str(tracks), "--all-frames"]) == 2
    assert "--all-frames writes --out as .csv or .ndjson" in capsys.readouterr().err
    assert main(["--weights", "kagt:zara1", "--file", str(tracks)]) == 2
    assert "give --frame" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse_args(["--weights", "kagt:zara1", "--file", "x", "--frame", "70", "--all-frames"])


def test_the_weights_help_names_every_registered_model(capsys):
    with pytest.raises(SystemExit):
        parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in ("social-stgcnn", *PRETRAINED):
        assert f"{name}:SCENE" in text, name


def test_a_25_fps_file_gets_a_warning_with_the_rate_to_pass(tmp_path, capsys):
    """Walkers at 1.3 m/s filmed at 25 fps: read as 0.4 s a step they would crawl at 0.13
    m/s; both CLIs say so once and name --fps 25, and --fps 25 resamples and is quiet."""
    f = tmp_path / "fast.txt"
    rows = [(t, p, 1.3 * t / 25.0, 2.0 * p) for t in range(0, 300) for p in (1, 2, 3)]
    np.savetxt(f, rows, fmt="%g", delimiter="\t")
    assert main(["--weights", "kagt:zara1", "--file", str(f), "--frame", "200"]) == 0
    err = capsys.readouterr().err
    assert err.count("likely at about 25 frames per second; if so, pass --fps 25") == 1
    assert main(["--weights", "kagt:zara1", "--file", str(f), "--frame", "200",
                 "--fps", "25"]) == 0
    assert "frames per second" not in capsys.readouterr().err
    from kagt_jax.commands.eval import main as eval_main

    assert eval_main(["--files", str(f), "--weights", "kagt:zara1", "--samples", "2",
                      "--metrics", "none"]) == 0
    assert "pass --fps 25" in capsys.readouterr().err


def test_the_eth_ucy_rates_raise_no_warning():
    from kagt_jax.data import load_split
    from kagt_jax.data.report import rate_hint, split_steps

    for scene in ("hotel", "univ", "zara1"):
        assert rate_hint(split_steps(load_split(scene, "test")), scene) is None
