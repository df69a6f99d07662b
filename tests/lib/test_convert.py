"""Pixel data and frame rates (issue 21): a homography in ETH's H.txt convention, a scale,
resampling to 0.4 s, through the loader, the data report and the CLIs."""

import numpy as np
import pytest

from kagt_jax.config import DataConfig
from kagt_jax.data import DataError, load_files, read_trajectory_file, resolve_data_root
from kagt_jax.data.convert import frame_step_for, load_homography, resample, to_world
from kagt_jax.data.report import format_report, report_files

# An image-to-world homography with the shape of ETH's seq_eth/H.txt (a nearly affine map
# of a camera looking down at an angle; the last row is not (0, 0, 1)).
H = np.array([[2.8128700e-02, 2.0091900e-03, -4.6693600e+00],
              [8.0625700e-04, 2.5195500e-02, -5.0608800e+00],
              [3.4555400e-04, 9.2512200e-05, 4.6255300e-01]])


@pytest.fixture(scope="module")
def hotel():
    return sorted((resolve_data_root() / "hotel" / "test").glob("*.txt"))[0]


def _write(path, rows):
    path.write_text("\n".join(f"{f:g}\t{p:g}\t{x:.10f}\t{y:.10f}" for f, p, x, y in rows) + "\n")


def test_pixels_made_with_the_inverse_homography_come_back_as_metres(hotel, tmp_path):
    rows = read_trajectory_file(hotel)
    hinv = np.linalg.inv(H)
    p = np.concatenate([rows[:, 2:4], np.ones((len(rows), 1))], 1) @ hinv.T
    px = rows.copy()
    px[:, 2:4] = p[:, :2] / p[:, 2:3]  # the file in pixels
    _write(tmp_path / "px.txt", px)
    hfile = tmp_path / "H.txt"
    hfile.write_text("\n".join("   ".join(f"{v:.7e}" for v in r) for r in H) + "\n")
    np.testing.assert_array_equal(load_homography(hfile), H)
    a = load_files([hotel], "m", use_cache=False)
    b = load_files([tmp_path / "px.txt"], "p", DataConfig(homography=str(hfile)),
                   use_cache=False)
    assert a.num_windows == b.num_windows
    np.testing.assert_allclose(b.pos, a.pos, atol=2e-4)
    assert "homography" in format_report(report_files([tmp_path / "px.txt"], "p",
                                                      DataConfig(homography=str(hfile))))


def test_scale_and_resampling(hotel, tmp_path):
    rows = read_trajectory_file(hotel)
    # 25 fps: nine frames in between every ETH frame, positions interpolated; in pixels of 2 cm.
    fine = []
    by_ped = {}
    for f, p, x, y in rows:
        by_ped.setdefault(p, []).append((f, x, y))
    for p, tr in by_ped.items():
        for (f0, x0, y0), (f1, x1, y1) in zip(tr, tr[1:], strict=False):
            fine.append((f0, p, x0 / 0.02, y0 / 0.02))
            if f1 - f0 != 10:  # a gap stays a gap
                continue
            for j in range(1, 10):
                fine.append((f0 + j, p, (x0 + (x1 - x0) * j / 10) / 0.02,
                             (y0 + (y1 - y0) * j / 10) / 0.02))
        f, x, y = tr[-1]
        fine.append((f, p, x / 0.02, y / 0.02))
    fine = np.array(sorted(fine))
    _write(tmp_path / "fine.txt", fine)
    cfg = DataConfig(scale=0.02, frame_step=frame_step_for(25.0))
    assert cfg.frame_step == 10
    b = load_files([tmp_path / "fine.txt"], "fine", cfg, use_cache=False)
    a = load_files([hotel], "m", use_cache=False)
    assert rows[:, 0].min() % 10 == 0  # the fine grid's every 10th frame is the original's
    assert a.num_windows == b.num_windows
    np.testing.assert_allclose(b.pos, a.pos, atol=1e-4)
    np.testing.assert_allclose(to_world(np.array([[50.0, 100.0]]), scale=0.02), [[1.0, 2.0]])
    kept = resample(fine, 10)
    assert set(np.unique(kept[:, 0] % 10)) == {0}


def test_bad_homography_and_rates_are_clear_errors(tmp_path):
    bad = tmp_path / "H.txt"
    bad.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(DataError, match="H.txt: a homography is 3 rows"):
        load_homography(bad)
    bad.write_text("1 0 0\n2 0 0\n0 0 1\n")
    with pytest.raises(DataError, match="singular"):
        load_homography(bad)
    with pytest.raises(ValueError, match="not a whole number"):
        frame_step_for(24.0)  # 9.6 frames per 0.4 s


def test_eval_cli_reads_pixels(hotel, tmp_path, capsys):
    from kagt_jax.commands.eval import main

    rows = read_trajectory_file(hotel)
    px = rows.copy()
    px[:, 2:4] /= 0.05
    _write(tmp_path / "px.txt", px)
    assert main(["--files", str(tmp_path / "px.txt"), "--weights", "social-stgcnn:zara1",
                 "--no-baselines", "--scale", "0.05", "--metrics", "none", "--samples",
                 "3"]) == 0
    out_px = capsys.readouterr().out
    assert main(["--files", str(hotel), "--weights", "social-stgcnn:zara1", "--no-baselines",
                 "--metrics", "none", "--samples", "3", "--name", "px"]) == 0
    out_m = capsys.readouterr().out
    line = lambda out: [x for x in out.splitlines() if x.startswith("social-stgcnn")][0]
    assert line(out_px).split()[1:3] == line(out_m).split()[1:3]
