"""Training loop: resume equivalence, sweeps, the NaN guard, the CLIs (small real subsets)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from kagt_jax.config import load_config
from kagt_jax.training.loop import TrainingDiverged, train
from kagt_jax.training.rundir import RunDir, load_run_variables
from kagt_jax.training.sweep import train_sweep, write_runs

from smoke_config import SMOKE

REPO = Path(__file__).resolve().parents[2]
# Few windows and two buckets keep compilation (the main cost here) small.
SMALL = SMOKE


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


# Resume equals the uninterrupted run: tests/lib/test_faults.py, a kill at each write of the
# checkpoint sequence (states, history and best epoch compared); a folder that holds a run
# is refused without --resume: test_resume_refuses_a_folder_without_what_it_needs there.


def test_sweep_member_equals_solo_run(tmp_path):
    cfg = SMALL.replace(train={"epochs": 1})
    res = train_sweep(cfg, alphas=[0.3, 0.0], seeds=[0, 1], mode="vmap")
    # The member with the MMD (its keys per member) against a solo run of the same alpha and
    # seed: smoke's programs, compiled once for the suite's small runs.
    solo = train(cfg.replace(train={"alpha": 0.3, "seed": 1}), tmp_path / "solo", progress=False)
    mem = next(m for m in res["members"] if m["alpha"] == 0.3 and m["seed"] == 1)
    for x, y in zip(_leaves(mem["best_state"].params), _leaves(solo["state"].params),
                    strict=True):
        np.testing.assert_allclose(x, y, atol=2e-5)
    assert abs(mem["best_val"] - solo["best_val"]) < 1e-4
    # Members differ (different alphas / seeds) and can be written as runs for bin/eval.py.
    vals = {round(m["best_val"], 6) for m in res["members"]}
    assert len(vals) == 4
    paths = write_runs(res, tmp_path / "sweep")
    cfg_r, v = load_run_variables(paths[0])
    assert cfg_r.train.alpha == 0.3 and "params" in v


def test_process_sweep_members_equal_solo_runs_and_resume(tmp_path):
    """bin/sweep.py's machinery: members run as pinned worker processes; an interrupted
    member continues from its checkpoint and ends as if never stopped."""
    from kagt_jax.training.sweep import member_config, sweep_specs

    cfg = SMALL
    solo = train(member_config(cfg, 0.3, 1), tmp_path / "solo", progress=False)
    root = tmp_path / "sweep"
    names = [s.name for s in sweep_specs(cfg, [0.3], [0, 1])]
    train(member_config(cfg, 0.3, 1), root / names[1], progress=False, stop_after=1)
    res = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="processes", workers=2,
                      root=root)
    assert res["mode"] == "processes" and len(res["members"]) == 2
    mem = next(m for m in res["members"] if m["seed"] == 1)
    assert len(mem["history"]) == 2 and mem["best_epoch"] == solo["best_epoch"]
    best_solo = RunDir(tmp_path / "solo").restore(solo["state"], solo["best_epoch"])[1]
    for x, y in zip(_leaves(mem["best_state"].params), _leaves(best_solo.params),
                    strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)
    # Everything is done: a second call trains nothing and returns the same members.
    # With a data root given, the workers get it; the caller's environment stays untouched.
    import os

    from kagt_jax.data import resolve_data_root

    before = dict(os.environ)
    again = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="processes", root=root,
                        data_root=resolve_data_root())
    assert dict(os.environ) == before
    assert [m["best_val"] for m in again["members"]] == [m["best_val"] for m in res["members"]]


def test_nan_guard_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    import kagt_jax.training.loop as tr

    train(SMALL, tmp_path / "r", progress=False, stop_after=1)
    best_before = RunDir(tmp_path / "r").read_best()
    real = tr.load_data

    def poisoned(cfg, data_root=None):
        t, v = real(cfg, data_root)
        t.rel[:] = np.nan
        return t, v

    monkeypatch.setattr(tr, "load_data", poisoned)
    with pytest.raises(TrainingDiverged, match=r"epoch 1, step 0"):
        train(SMALL, tmp_path / "r", resume=True, progress=False)
    run = RunDir(tmp_path / "r")
    assert run.read_best() == best_before
    assert run.epochs() == [0]  # epoch 0's save, in flight when epoch 1 diverged, committed
    _, v = load_run_variables(tmp_path / "r")
    assert all(np.all(np.isfinite(x)) for x in _leaves(v))


def test_cli_eval_of_a_run_folder(tmp_path):
    """bin/eval.py --run on a committed run folder beside the released weights (the CLI
    training of a small run and its evaluation are the fault probe's first two cases,
    tests/repro/test_fault_probe.py)."""
    run = REPO / "results" / "runs" / "eth-base-a0-s0"
    out = tmp_path / "res.json"
    cmd = [sys.executable, str(REPO / "bin" / "eval.py"), "--run", str(run), "--scene", "eth",
           "--json", str(out), "--weights", "social-stgcnn", "--samples", "5"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(out.read_text())
    assert set(res["models"]) == {"base-a0-s0", "social-stgcnn", "linear", "cv"}
    eth = res["models"]["base-a0-s0"]["scenes"]["eth"]
    assert np.isfinite(eth["ade"]) and eth["ade"] > 0 and "var_ade" in eth
    assert "Table 1" in r.stdout and "base-a0-s0" in r.stdout


def test_cli_errors_are_clear(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nepochz = 3\n")
    r = subprocess.run([sys.executable, str(REPO / "bin" / "train.py"), "--config", str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown key 'epochz'" in r.stderr
    r = subprocess.run([sys.executable, str(REPO / "bin" / "eval.py"), "--scene", "eth",
                        "--data-root", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "KAGT_DATA_ROOT" in r.stderr


@pytest.mark.parametrize("name", sorted(str(p.relative_to(REPO / "configs"))
                                         for p in (REPO / "configs").rglob("*.toml")))
def test_configs_load(name):
    cfg = load_config(REPO / "configs" / name)
    assert cfg.train.epochs >= 1


def test_run_rows_group_by_scene_and_keep_duplicates_apart(tmp_path):
    from kagt_jax.evaluation.sources import run_sources

    for name, scene in (("a", "eth"), ("b", "hotel"), ("c", "eth")):
        RunDir(tmp_path / name).write_config(SMALL.replace(scene=scene))
    rows = run_sources([tmp_path / "a", tmp_path / "b", tmp_path / "c"])
    assert set(rows) == {"st_graph-a0.3-s0", "c"}


def test_an_unwritable_cache_folder_does_not_stop_training(tmp_path):
    """KAGT_CACHE_DIR where nothing can be written (issue 50, defect 7): the run trains with
    the bundled data laid out in a temporary folder, and says so once, naming the folder
    and the variable (the compilation cache stays the suite's own)."""
    env = {**os.environ, "KAGT_CACHE_DIR": "/proc/kagt-jax-cache"}
    cmd = [sys.executable, str(REPO / "bin" / "train.py"), "--config",
           str(REPO / "configs" / "smoke.toml"), "--scene", "eth", "--epochs", "1",
           "--devices", "1", "--quiet", "--workdir", str(tmp_path / "run")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = [x for x in r.stderr.splitlines() if "/proc/kagt-jax-cache cannot be written" in x]
    assert len(lines) == 1 and "KAGT_CACHE_DIR" in lines[0], r.stderr[-2000:]
    assert (tmp_path / "run" / "best.json").is_file()


def test_vmapped_members_run_the_matmul_form_on_the_cpu():
    """A vmapped sweep's members compute the TXP-CNN as a matmul on the CPU (a vmapped
    convolution runs as a loop of small ones there; docs/decisions.md); solo training keeps
    XLA's convolution, and an unknown form is refused."""
    from kagt_jax.model.network import model_of
    from kagt_jax.training.steps import member_conv
    from kagt_jax.training.sweep import stack_members

    assert member_conv() == ("matmul" if jax.default_backend() == "cpu" else "conv")
    assert member_conv("conv") == "conv"
    mem = stack_members(SMALL, [(0.3, 0), (0.0, 1)], 3, member_conv())
    assert mem.state.apply_fn.__self__.conv == member_conv()
    assert model_of(SMALL).conv == "conv"
    with pytest.raises(ValueError, match="conv must be"):
        model_of(SMALL, conv="im2col")


def test_vmapped_init_is_each_member_initialised_alone():
    """``stack_members`` initialises all members in one ``jax.vmap``: the same numbers as
    ``init_state`` member by member."""
    from kagt_jax.training.steps import init_state
    from kagt_jax.training.sweep import stack_members

    mem = stack_members(SMALL, [(0.3, 0), (0.0, 2)], 5)
    np.testing.assert_array_equal(mem.alpha, np.float32([0.3, 0.0]))
    assert mem.loss_root.shape == (2,)
    for m, seed in enumerate((0, 2)):
        one = init_state(SMALL, 5, seed=seed)
        for x, y in zip(_leaves(mem.state), _leaves(one), strict=True):
            np.testing.assert_array_equal(x[m], y)


def _interrupt_after(monkeypatch, n: int):
    """Make the sweep's n-th next epoch raise KeyboardInterrupt (a kill between epochs)."""
    import kagt_jax.training.sweep as sw

    real, calls = sw.train_epoch, []

    def epoch(*a, **k):
        calls.append(1)
        if len(calls) > n:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(sw, "train_epoch", epoch)


def test_vmapped_sweep_saves_every_member_and_resumes(tmp_path, monkeypatch):
    """With a root each member is a run folder, saved every epoch; an interrupted sweep
    called again resumes and ends as the uninterrupted one (histories, best epochs, states)."""
    cfg = SMALL.replace(train={"epochs": 3})
    full = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap", root=tmp_path / "a")
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap", root=tmp_path / "b")
    monkeypatch.undo()
    for p in (tmp_path / "b").iterdir():
        assert [h["epoch"] for h in RunDir(p).read_history()] == [0]
    again = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap", root=tmp_path / "b")
    for m0, m1 in zip(full["members"], again["members"], strict=True):
        assert m1["diverged"] is None
        assert [h["epoch"] for h in m1["history"]] == [0, 1, 2]
        assert m1["best_epoch"] == m0["best_epoch"]
        np.testing.assert_allclose([h["val_loss"] for h in m1["history"]],
                                   [h["val_loss"] for h in m0["history"]], rtol=1e-5)
        for x, y in zip(_leaves(m1["best_state"]), _leaves(m0["best_state"]), strict=True):
            np.testing.assert_allclose(x, y, atol=1e-5)
        cfg_r, v = load_run_variables(m1["path"])  # each folder a run bin/eval.py reads
        assert cfg_r.train.seed == m1["seed"] and "params" in v


def test_a_diverged_member_is_masked_and_the_others_go_on(tmp_path, monkeypatch):
    """A member whose loss turns NaN is reported and keeps its best epoch; the other member
    trains on as if alone in the sweep; when every member diverges the sweep stops."""
    import kagt_jax.training.sweep as sw

    cfg = SMALL.replace(train={"epochs": 2})
    clean = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap")
    real = sw.train_epoch

    def nan_member(members):
        def epoch(ctx, state, e, *a, **k):
            state, losses, val, took = real(ctx, state, e, *a, **k)
            if e == 1:
                loss = np.array(losses.loss)
                loss[:, members] = np.nan
                losses = losses._replace(loss=loss)
            return state, losses, val, took
        return epoch

    monkeypatch.setattr(sw, "train_epoch", nan_member([1]))
    res = train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap", root=tmp_path / "s")
    m0, m1 = res["members"]
    assert m0["diverged"] is None and m1["diverged"]["epoch"] == 1
    assert "non-finite loss at epoch 1" in m1["diverged"]["reason"]
    assert [h["epoch"] for h in m1["history"]] == [0] and m1["best_epoch"] == 0
    assert json.loads((Path(m1["path"]) / "diverged.json").read_text())["epoch"] == 1
    np.testing.assert_allclose([h["val_loss"] for h in m0["history"]],
                               [h["val_loss"] for h in clean["members"][0]["history"]],
                               rtol=1e-6)
    monkeypatch.setattr(sw, "train_epoch", nan_member([0, 1]))
    with pytest.raises(TrainingDiverged, match="every member of the sweep diverged"):
        train_sweep(cfg, alphas=[0.3], seeds=[0, 1], mode="vmap")


def test_sweep_cli_vmap_mode_writes_run_folders(tmp_path, capsys):
    """``bin/sweep.py --mode vmap``: the members in one program, each a run folder bin/eval.py
    reads; ``--mode vmap`` with the Ray backend is a user error."""
    from kagt_jax.commands.sweep import main

    argv = ["--config", str(REPO / "configs" / "smoke.toml"), "--scene", "eth", "--alphas",
            "0.3", "--seeds", "0,1", "--epochs", "1", "--root", str(tmp_path), "--mode", "vmap"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "alpha 0.3 seed 1: best epoch 0" in out
    folders = sorted(p.name for p in tmp_path.iterdir())
    assert len(folders) == 2 and all(load_run_variables(tmp_path / f)[1] for f in folders)
    assert main(argv + ["--backend", "ray"]) == 2
