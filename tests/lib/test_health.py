"""Model health (BatchNorm gains) and the val stress test, on committed runs."""

import subprocess
import sys
from pathlib import Path

import numpy as np

from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import evaluate_split, scene_key
from kagt_jax.evaluation.health import GAIN_WARN, bn_health, scale_split, stress_test
from kagt_jax.training.rundir import load_run_variables

REPO = Path(__file__).resolve().parents[2]
RUNS = REPO / "results" / "runs"


def test_health_flags_the_collapsed_layer_and_not_the_base():
    cfg, v = load_run_variables(RUNS / "eth-st_graph-a0.3-s2")
    h = bn_health(v, cfg.model.bn_eps, cfg.model)
    assert set(h["layers"]) == {"res_bn", "tcn_bn1", "tcn_bn2"}
    g = h["layers"]["tcn_bn1"]
    assert g["min_var"] < 1e-5 and g["max_gain"] > 200 > GAIN_WARN
    np.testing.assert_allclose(g["max_gain"], 1 / np.sqrt(g["min_var"] + 1e-5), rtol=1e-9)
    assert len(h["warnings"]) == 1 and "tcn_bn1" in h["warnings"][0]
    cfg, v = load_run_variables(RUNS / "eth-base-a0-s2")
    h = bn_health(v, cfg.model.bn_eps, cfg.model)
    assert h["layers"]["tcn_bn1"]["max_gain"] < 20 and h["warnings"] == []


def test_scale_split_makes_walkers_faster_about_their_first_point():
    s = load_split("hotel", "val").subset(np.arange(40))
    x = scale_split(s, 2.0)
    np.testing.assert_allclose(x.rel, 2 * s.rel, atol=1e-5)
    np.testing.assert_allclose(x.pos[:, 0], s.pos[:, 0], atol=1e-5)
    np.testing.assert_allclose(x.pos[:, 1:] - x.pos[:, :-1], x.rel[:, 1:], atol=1e-4)
    assert np.all(x.pos.transpose(0, 2, 1, 3)[s.mask == 0] == 0)
    assert x.num_windows == s.num_windows


def test_stress_test_scale_one_is_the_plain_evaluation_and_cv_scales_linearly():
    cfg, v = load_run_variables(RUNS / "hotel-base-a0-s0")
    val = load_split("hotel", "val").subset(np.arange(60))
    st = stress_test(cfg, v, val, scales=(1.0, 2.0), samples=5)
    plain = evaluate_split((cfg.model, v), val, 5, scene_key(0, "hotel"))
    np.testing.assert_allclose(st["scales"]["1"]["ade"], plain["ade"].mean(), rtol=1e-6)
    np.testing.assert_allclose(st["scales"]["1"]["nll"], plain["nll"].mean(), rtol=1e-6)
    one, two = st["scales"]["1"], st["scales"]["2"]
    np.testing.assert_allclose(two["cv_ade"], 2 * one["cv_ade"], rtol=1e-4)
    np.testing.assert_allclose(two["cv_fde"], 2 * one["cv_fde"], rtol=1e-4)
    assert two["ade"] > one["ade"]


def _eval(*args):
    return subprocess.run([sys.executable, str(REPO / "bin" / "eval.py"), *args],
                          capture_output=True, text=True, cwd=REPO)


def test_eval_cli_health(tmp_path):
    r = _eval("--run", str(RUNS / "eth-st_graph-a0.3-s2"), str(RUNS / "eth-base-a0-s2"),
              "--health", "--json", str(tmp_path / "h.json"))
    assert r.returncode == 0, r.stderr
    assert "tcn_bn1" in r.stdout and r.stdout.count("warning:") == 1
    assert (tmp_path / "h.json").is_file()
    r = _eval("--health")
    assert r.returncode == 2 and "--run" in r.stderr
