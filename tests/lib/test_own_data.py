"""Bring your own data: any scene folder, --files, the data report, the predictor, plots."""

import importlib
import json
import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from kagt_jax.data import (
    DataError,
    load_files,
    load_split,
    resolve_data_root,
    resolve_scenes,
    scene_names,
)
from kagt_jax.data.readers import parse_trajectory_text
from kagt_jax.data.report import format_report, report_files, summary_line
from kagt_jax.data.windows import window_file
from kagt_jax.evaluation.evaluate import evaluate_split
from kagt_jax.evaluation.predict import Predictor, scene_moment

REPO = Path(__file__).resolve().parents[2]


def _cli(name):
    return importlib.import_module(f"kagt_jax.commands.{name}")  # bin/<name>.py's command


@pytest.fixture(scope="module")
def own_root(tmp_path_factory, data_root):
    """A data root with two non-ETH scene names holding real ETH/UCY files."""
    root = tmp_path_factory.mktemp("own")
    for scene, src in (("pets", "zara1"), ("mall_2", "eth")):
        for split in ("test",) if scene == "pets" else ("train", "val", "test"):
            d = root / scene / split
            d.mkdir(parents=True)
            for f in (data_root / src / split).glob("*.txt"):
                shutil.copy(f, d / f.name)
    (root / "notes").mkdir()  # a folder that is not a scene
    return root


def _same_windows(a, b):
    assert a.num_windows == b.num_windows
    np.testing.assert_array_equal(a.n, b.n)
    np.testing.assert_array_equal(a.pos, b.pos)
    np.testing.assert_array_equal(a.mask, b.mask)


def test_any_scene_name_under_any_root(own_root, data_root):
    assert scene_names(own_root) == ["mall_2", "pets"]
    assert resolve_scenes(own_root, "all") == ["mall_2", "pets"]
    # the bundled root: the five ETH/UCY scenes, then the all-scenes training scene (no test/)
    assert scene_names(data_root) == ["eth", "hotel", "univ", "zara1", "zara2", "eth_ucy"]
    assert resolve_scenes(data_root, "all", "test") == ["eth", "hotel", "univ", "zara1", "zara2"]
    _same_windows(load_split("pets", "test", data_root=own_root), load_split("zara1", "test"))
    with pytest.raises(DataError, match=r"scene\(s\) nope not found .* scenes found: mall_2, pets"):
        resolve_scenes(own_root, "pets,nope")
    with pytest.raises(DataError, match=r"scene 'pets' has no train/ folder .* it has: test/"):
        load_split("pets", "train", data_root=own_root)


def test_errors_say_what_was_found(tmp_path):
    (tmp_path / "a.txt").write_text("0 1 0 0\n")
    with pytest.raises(DataError, match=r"holds no scene folder; it holds: a\.txt"):
        resolve_data_root(tmp_path)
    scene = tmp_path / "s"
    (scene / "test").mkdir(parents=True)
    with pytest.raises(DataError, match=r"is itself a scene folder .* --scene s"):
        resolve_data_root(scene)
    with pytest.raises(DataError, match=r"no trajectory files .* it holds: nothing"):
        load_split("s", "test", data_root=tmp_path)


def test_csv_with_reordered_header_gives_the_same_windows(tmp_path, data_root):
    src = data_root / "hotel" / "test" / "biwi_hotel.txt"
    rows = np.loadtxt(src)
    lines = ["x,y,speed,ped_id,frame"] + [f"{float(x)!r},{float(y)!r},0.5,{p:g},{f:g}"
                                         for f, p, x, y in rows]
    d = tmp_path / "h" / "test"
    d.mkdir(parents=True)
    (d / "hotel.csv").write_text("\n".join(lines) + "\n")
    _same_windows(load_split("h", "test", data_root=tmp_path), load_split("hotel", "test"))


def _interleaved_file() -> str:
    """Two tracks on even tens, two on odd fives (interleaved ids), two on every five (kept),
    one short track, one long track alone."""
    lines = []
    for p in (1, 2):
        lines += [f"{f} {p} {f / 10:.2f} {p}.0" for f in range(0, 260, 10)]
    for p in (3, 4):
        lines += [f"{f} {p} {f / 10:.2f} {p}.0" for f in range(5, 260, 10)]
    for p in (5, 6):
        lines += [f"{f} {p} {f / 10:.2f} {p}.0" for f in range(0, 260, 5)]
    lines += [f"{f} 7 1.0 1.0" for f in range(0, 25, 5)]
    lines += [f"{f} 8 {f / 10:.2f} 8.0" for f in range(300, 405, 5)]
    return "\n".join(lines) + "\n"


def test_report_counts_interleaved_ids_short_and_lonely_tracks(tmp_path):
    text = _interleaved_file()
    st = window_file(parse_trajectory_text(text, "x.txt"))[3]
    assert st["rows"] == 2 * 26 + 2 * 26 + 2 * 52 + 5 + 21
    assert st["pedestrians"] == 8 and st["kept"] == 2
    assert st["dropped"] == {"short": 1, "gaps": 4, "alone": 1}
    assert st["step"] == 5.0 and st["track_steps"] == {"5": 4, "10": 4}
    # 52 frames of peds 5 and 6: 33 windows of 20, two pedestrians each.
    assert st["windows"] == 33 and st["ped_windows"] == 66
    f = tmp_path / "x.txt"
    f.write_text(text)
    rep = report_files([f], "demo")
    w = "\n".join(rep["warnings"])
    assert "4 of 8 tracks step by 10" in w and "interleaved" in w
    assert "5 of the 7 tracks long enough for a window (71%) dropped" in w
    line = summary_line(rep)
    assert "8 tracks: 2 kept, 6 dropped (short 1, gaps 4, alone 1)" in line
    assert "33 windows, 66 pedestrian-windows; frame step 5" in line
    full = format_report(rep)
    assert "x.txt" in full and "warnings:" in full


def test_bin_data_report_prints_the_report(tmp_path, capsys, data_root):
    (tmp_path / "x.txt").write_text(_interleaved_file())
    assert _cli("data").main(["report", str(tmp_path / "x.txt"), str(data_root / "eth" / "test"),
                              "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "data report: x" in out and "data report: eth/test" in out
    reps = json.loads((tmp_path / "r.json").read_text())
    assert [r["total"]["windows"] for r in reps] == [33, 70]
    assert reps[1]["total"]["ped_windows"] == 181  # READING's count for eth/test


def test_the_standard_data_has_no_warnings(data_root):
    for scene in scene_names(data_root):
        for split in ("train", "val", "test"):
            if (data_root / scene / split).is_dir():  # eth_ucy (all scenes) has no test/
                assert load_split(scene, split).report["warnings"] == [], (scene, split)


def test_eval_any_scene_and_files_with_one_released_model(own_root, tmp_path, capsys, data_root):
    ev = _cli("eval")
    out = tmp_path / "own.json"
    assert ev.main(["--data-root", str(own_root), "--scene", "pets",
                    "--weights", "social-stgcnn:zara1", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    assert "data pets/test: 1 file" in err
    got = json.loads(out.read_text())["models"]
    ref = tmp_path / "ref.json"
    assert ev.main(["--scene", "zara1", "--json", str(ref)]) == 0
    want = json.loads(ref.read_text())["models"]
    # The mean trajectory is deterministic: the same model on the same file, whatever its name.
    for k in ("mean_ade", "mean_fde"):
        assert got["social-stgcnn:zara1"]["scenes"]["pets"][k] == pytest.approx(
            want["social-stgcnn"]["scenes"]["zara1"][k], abs=1e-6)
        assert got["cv"]["scenes"]["pets"][k] == pytest.approx(
            want["cv"]["scenes"]["zara1"][k], abs=1e-9)
    # --files: a folder as one test set named after it (a split folder: after its scene).
    fj = tmp_path / "files.json"
    assert ev.main(["--files", str(data_root / "zara1" / "test"), "--weights",
                    "social-stgcnn:zara1", "--no-baselines", "--json", str(fj)]) == 0
    files = json.loads(fj.read_text())["models"]["social-stgcnn:zara1"]["scenes"]
    assert files["zara1"]["ade"] == pytest.approx(want["social-stgcnn"]["scenes"]["zara1"]["ade"],
                                                  abs=1e-6)  # zara1 keeps its sampling key
    # Plain social-stgcnn on a scene that is not ETH/UCY: a clear error, exit 2.
    assert ev.main(["--data-root", str(own_root), "--scene", "pets"]) == 2
    assert "social-stgcnn:SCENE" in capsys.readouterr().err


def test_train_on_an_own_scene(own_root, tmp_path, capsys):
    rc = _cli("train").main(["--data-root", str(own_root), "--scene", "mall_2", "--model",
                             "base", "--config", str(REPO / "configs" / "smoke.toml"),
                             "--epochs", "1", "--alpha", "0",
                             "--workdir", str(tmp_path / "run"), "--quiet"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "data mall_2/train: 7 files" in err and "data mall_2/val" in err
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["scene"] == "mall_2" and cfg["data"]["data_root"] == str(own_root.resolve())
    # bin/train.py's default --devices auto: two CPU devices on two cores (conftest has two).
    from kagt_jax.runtime import available_cores

    row = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[0])
    assert row["devices"] == min(2, available_cores(), len(jax.local_devices()))
    # The run evaluates on another own scene (not an ETH/UCY one: no leave-one-out pairing).
    out = tmp_path / "e.json"
    assert _cli("eval").main(["--data-root", str(own_root), "--scene", "pets", "--run",
                              str(tmp_path / "run"), "--no-baselines", "--samples", "3",
                              "--json", str(out)]) == 0
    assert "pets" in json.loads(out.read_text())["models"]["run"]["scenes"]


@pytest.fixture(scope="module")
def hotel_pred():
    return Predictor.from_released("hotel")


def test_predictor_shapes_padding_and_agreement_with_eval(hotel_pred):
    split = load_split("hotel", "test")
    w = int(np.argmax(split.n))
    n = int(split.n[w])
    world = split.world(w).transpose(1, 0, 2)  # [n, 20, 2] where the file puts them
    obs, gt = world[:, :8], world[:, 8:]
    key = jax.random.PRNGKey(7)
    out = hotel_pred.predict(obs, samples=20, key=key, window_id=w, order="given")
    assert out.samples.shape == (20, n, 12, 2) and out.mean.shape == (n, 12, 2)
    assert out.mu.shape == out.sigma.shape == (n, 12, 2) and out.rho.shape == (n, 12)
    assert (out.sigma > 0).all() and (np.abs(out.rho) < 1).all()
    # The evaluation of the same window with the same key scores the same samples.
    ev = evaluate_split((hotel_pred.model_cfg, hotel_pred.variables), split, 20, key)
    first = int(split.n[:w].sum())
    err = np.linalg.norm(out.samples - gt[None], axis=-1)
    np.testing.assert_allclose(err.mean(-1).min(0), ev["ade"][first:first + n], atol=2e-5)
    np.testing.assert_allclose(err[..., -1].min(0), ev["fde"][first:first + n], atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(out.mean - gt, axis=-1).mean(-1),
                               ev["mean_ade"][first:first + n], atol=2e-5)
    # Padding invariance: a bigger bucket, and a batch with other scenes and masked slots.
    wide = Predictor(hotel_pred.model_cfg, hotel_pred.variables, buckets=(64,))
    o2 = wide.predict(obs, samples=20, key=key, window_id=w, order="given")
    np.testing.assert_allclose(o2.samples, out.samples, atol=2e-5)
    other = np.random.default_rng(0).normal(size=(2, 5, 8, 2)).cumsum(2).astype(np.float32)
    batch = np.zeros((3, n + 2, 8, 2), np.float32)
    mask = np.zeros((3, n + 2), np.float32)
    batch[0, :n], mask[0, :n] = obs, 1
    batch[1:, :5], mask[1:, :5] = other, 1
    ob = hotel_pred.predict_batch(batch, mask, samples=20, key=key, window_ids=[w, 0, 1])
    assert ob.samples.shape == (3, 20, n + 2, 12, 2)
    np.testing.assert_allclose(ob.samples[0, :, :n], out.samples, atol=2e-5)
    np.testing.assert_allclose(ob.mu[0, :n], out.mu, atol=2e-6)
    assert not ob.samples[0, :, n:].any()
    assert list(hotel_pred.predict(obs[:, :7]).status) == ["padded"] * n  # a short history
    with pytest.raises(ValueError, match=r"observed must be \[N, T, 2\]"):
        hotel_pred.predict(obs[:, :, :1])


def test_scene_moment_cuts_a_file_at_a_frame():
    rows = parse_trajectory_text(_interleaved_file(), "x.txt")
    m = scene_moment(rows, 100.0)
    assert list(m.ids) == [5.0, 6.0]  # only 5 and 6 are at every frame id 65..100
    np.testing.assert_array_equal(m.obs_frames, np.arange(65, 105, 5))
    assert m.observed.shape == (2, 8, 2) and np.isfinite(m.ground_truth).all()
    np.testing.assert_allclose(m.ground_truth[0, :, 0], np.arange(105, 165, 5) / 10)
    late = scene_moment(rows, 250.0)  # the file ends: no ground truth
    assert np.isnan(late.ground_truth).all()
    with pytest.raises(ValueError, match="not a frame id of the file"):
        scene_moment(rows, 101.0)
    with pytest.raises(ValueError, match="needs 8 observed frames"):
        scene_moment(rows, 10.0)


def test_predict_cli_writes_json_and_a_png_headless(tmp_path, data_root, capsys):
    f = data_root / "zara1" / "test" / "crowds_zara01.txt"
    out, png = tmp_path / "p.json", tmp_path / "p.png"
    assert _cli("predict").main(["--weights", "social-stgcnn:zara1", "--file", str(f),
                                 "--frame", "3000", "--samples", "5", "--out", str(out),
                                 "--plot", str(png)]) == 0
    doc = json.loads(out.read_text())
    n = len(doc["pedestrians"])
    assert n >= 1 and np.asarray(doc["samples"]).shape == (5, n, 12, 2)
    assert np.asarray(doc["sigma"]).shape == (n, 12, 2) and len(doc["ground_truth"]) == n
    assert doc["observed_frames"][-1] == 3000 and len(doc["observed_frames"]) == 8
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert _cli("predict").main(["--weights", "social-stgcnn", "--file", str(f),
                                 "--frame", "3000"]) == 2
    assert "social-stgcnn:SCENE" in capsys.readouterr().err


def test_eval_plot_dir_saves_k_windows_per_scene(tmp_path):
    d = tmp_path / "plots"
    assert _cli("eval").main(["--scene", "eth", "--samples", "3", "--no-baselines",
                              "--plot-dir", str(d), "--plot-windows", "2"]) == 0
    pngs = sorted(d.glob("*.png"))
    assert [p.name for p in pngs] == ["social-stgcnn-eth-test-w0000.png",
                                      "social-stgcnn-eth-test-w0069.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in pngs)


def test_load_files_names_the_split(data_root):
    s = load_files(sorted((data_root / "eth" / "test").glob("*.txt")), "mine")
    assert s.name == "mine" and s.report["name"] == "mine" and s.num_windows == 70
