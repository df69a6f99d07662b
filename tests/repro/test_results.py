"""Committed result folders: export a run, evaluate the folder without orbax, same numbers."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from kagt_jax.evaluation.categories import CATEGORIES
from kagt_jax.evaluation.metrics import METRICS
from kagt_jax.training.loop import train
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.variables import flatten_variables, load_variables_npz
from kagt_repro.results import FIELD_KEYS, add_field_metrics, export_run

from smoke_config import SMOKE

REPO = Path(__file__).resolve().parents[2]

SMALL = SMOKE.replace(
    model={"variant": "base"},
    train={"epochs": 1, "alpha": 0.0},
)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("res")
    train(SMALL, tmp / "run", progress=False)
    dest = export_run(tmp / "run", tmp / "results", samples=5, seed=3)
    return tmp, dest


def test_export_writes_the_small_files(exported):
    tmp, dest = exported
    assert dest.name == "eth-base-a0-s0"
    for f in ("config.json", "metrics.jsonl", "best.json", "result.json", "best.npz"):
        assert (dest / f).is_file(), f
    assert not (dest / "ckpt").exists() and not (dest / "checkpoints").exists()
    r = json.loads((dest / "result.json").read_text())
    assert r["samples"] == 5 and r["seed"] == 3 and r["scene"] == "eth"
    for k in ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde", "var_ade"):
        assert np.isfinite(r[k]) and r[k] > 0
    assert (dest / "best.npz").stat().st_size < 200_000
    # The field metrics (issue 21): every one, KDE-NLL's draw and the categories.
    for k in FIELD_KEYS:
        assert k in r, k
    assert r["kde_samples"] >= 2 and set(r["categories"]) <= set(CATEGORIES)
    assert sum(c["n_peds"] for c in r["categories"].values()) == r["n_peds"]


def test_field_metrics_are_added_to_an_older_result(exported, tmp_path):
    import shutil

    _, dest = exported
    old = tmp_path / dest.name
    shutil.copytree(dest, old)
    r = json.loads((old / "result.json").read_text())
    full = dict(r)
    for k in (*FIELD_KEYS, "kde_samples", "categories"):
        del r[k]
    (old / "result.json").write_text(json.dumps(r))
    add_field_metrics(old)
    again = json.loads((old / "result.json").read_text())
    assert again.pop("field_metrics_commit")  # which code added them
    assert again == full  # the same numbers as the export computed, nothing else touched
    r["ade"] += 0.01  # a result.json that no longer matches its weights is refused
    (old / "result.json").write_text(json.dumps(r))
    with pytest.raises(ValueError, match="re-evaluates to"):
        add_field_metrics(old)


def test_folder_loads_the_same_variables(exported):
    tmp, dest = exported
    _, a = load_run_variables(tmp / "run")
    _, b = load_run_variables(dest)
    fa, fb = flatten_variables(a), flatten_variables(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        np.testing.assert_array_equal(fa[k], fb[k])


def test_eval_of_folder_reproduces_result_json(exported, tmp_path):
    from kagt_jax.commands import eval as eval_cli  # bin/eval.py

    _, dest = exported
    out = tmp_path / "e.json"
    rc = eval_cli.main(["--run", str(dest), "--scene", "eth", "--samples", "5", "--seed", "3",
                        "--no-baselines", "--protocol", "both", "--metrics", ",".join(METRICS),
                        "--json", str(out)])
    assert rc == 0
    got = json.loads(out.read_text())["models"]["base-a0-s0"]["scenes"]["eth"]
    want = json.loads((dest / "result.json").read_text())
    for k in ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde", "var_ade",
              "var_fde", "nll", *METRICS):
        assert got[k] == pytest.approx(want[k], abs=1e-6), k
    # The other samplers' numbers too.
    for sampler, extra in (("qmc", []), ("coherent", ["--coherence", "1"])):
        rc = eval_cli.main(["--run", str(dest), "--scene", "eth", "--samples", "5", "--seed",
                            "3", "--no-baselines", "--protocol", "both", "--sampler", sampler,
                            *extra, "--json", str(out)])
        assert rc == 0
        got = json.loads(out.read_text())["models"]["base-a0-s0"]["scenes"]["eth"]
        for k in ("ade", "fde", "joint_ade", "joint_fde"):
            assert got[k] == pytest.approx(want["samplers"][sampler][k], abs=1e-6), (sampler, k)


def test_mismatched_npz_is_a_clear_error(exported, tmp_path):
    _, dest = exported
    _, v = load_run_variables(dest)
    flat = flatten_variables(v)
    flat.pop("params/lift/kernel")
    np.savez(tmp_path / "bad.npz", **flat)
    with pytest.raises(ValueError, match="lift/kernel"):
        load_variables_npz(tmp_path / "bad.npz", v)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz"):
        load_variables_npz(tmp_path / "junk.npz", v)


def test_parity_report_renders_a_row_per_scene_and_a_png(tmp_path):
    from kagt_jax.training.queue import RunSpec
    from kagt_repro.parity import parity_report

    rng = np.random.default_rng(0)
    specs, minima = [], []
    for seed in (0, 1):
        spec = RunSpec(str(REPO / "configs" / "base.toml"), "hotel", seed)
        d = tmp_path / "results" / spec.name
        d.mkdir(parents=True)
        val = -1.5 - 0.1 * seed + 0.01 * rng.standard_normal(250)
        minima.append(val.min())
        rows = [{"epoch": e, "val_loss": float(v), "train_nll": -1.8,
                 "val_loss_recompute": float(v) - 0.05} for e, v in enumerate(val)]
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        (d / "result.json").write_text(json.dumps({"ade": 0.5 + seed, "fde": 1.0}))
        specs.append(spec)
    text = parity_report(specs, tmp_path / "results", tmp_path / "fig")
    row = next(line for line in text.splitlines() if line.startswith("| hotel | 0,1 |"))
    best = [float(x) for x in row.split("|")[3].split("/")]
    assert best == pytest.approx(minima, abs=6e-4)
    assert f"{np.mean(minima):.3f}" in row and "-1.917" in row  # mean and the reference run
    assert "1.00 ± 0.71 / 1.00 ± 0.00" in row  # test ADE/FDE mean +- sd (ddof 1) over seeds
    png = tmp_path / "fig" / "parity_hotel.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_export_of_an_also_recompute_run_has_both_results(tmp_path):
    cfg = SMALL.replace(train={"also_recompute": True, "bn_eval_windows": 32})
    train(cfg, tmp_path / "run", progress=False)
    dest = export_run(tmp_path / "run", tmp_path / "results", samples=3, seed=0)
    r = json.loads((dest / "result.json").read_text())
    assert (dest / "best_recompute.npz").is_file()
    assert r["recompute"]["samples"] == 3 and np.isfinite(r["recompute"]["ade"])
    assert r["recompute"]["best"]["epoch"] == 0  # one epoch: the only candidate


def test_provenance_names_the_commit_of_its_first_call(monkeypatch):
    """The commit is asked of git once (a queue asks when it starts): an export hours later
    (the checkout moved on, or git is gone) still names the code that ran."""
    import subprocess

    from kagt_jax import provenance as prov

    first = prov.loaded_commit()

    def no_git(*a, **k):
        raise AssertionError("provenance() must not ask git after the first call")

    monkeypatch.setattr(subprocess, "run", no_git)
    monkeypatch.setattr(prov.subprocess, "run", no_git)
    assert prov.provenance()["commit"] == (first or "unknown")
    monkeypatch.setattr(prov, "_COMMIT", "abc1234")
    assert prov.provenance()["commit"] == "abc1234"


def test_no_git_at_import_and_unknown_outside_a_checkout(tmp_path):
    """Importing the package runs no subprocess; outside a git checkout the commit is
    "unknown" and nothing of git's reaches the terminal."""
    import shutil
    import subprocess

    shutil.copytree(REPO / "kagt_jax", tmp_path / "kagt_jax",
                    ignore=shutil.ignore_patterns("__pycache__"))
    code = ("import subprocess\n"
            "def boom(*a, **k): raise SystemExit('subprocess at import')\n"
            "subprocess.run = boom\n"
            "import kagt_repro.results, kagt_repro.report, kagt_jax.training\n"
            "import importlib, kagt_jax.provenance as p\n"
            "importlib.reload(subprocess)\n"
            "p.subprocess = subprocess\n"
            "print(p.provenance()['commit'])\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                       text=True, env={**__import__("os").environ, "PYTHONPATH": str(tmp_path),
                                       "GIT_CEILING_DIRECTORIES": str(tmp_path.parent)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "unknown"
    assert "usage" not in r.stderr.lower() and "git" not in r.stderr.lower()
