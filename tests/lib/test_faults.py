"""The fault suite: a kill at each point of the checkpoint sequence, damaged checkpoints,
the run-folder lock, bad config values and bad data files (issue 10)."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from kagt_jax.config import config_from_dict, validate
from kagt_jax.data import DataError, parse_trajectory_text, read_trajectory_file
from kagt_jax.training.loop import WRITE_POINTS, train
from kagt_jax.training.rundir import CheckpointError, RunDir, RunLocked

from smoke_config import SMOKE

REPO = Path(__file__).resolve().parents[2]
# configs/smoke.toml's shapes (tests/smoke_config.py); at this rate the validation loss goes
# 1.63, 1.24, 1.87: the best epoch (1) is not the last, so the best checkpoint is not the
# newest and orbax's policy has both to keep, and the second best (0) is older than the two
# newest, so the policy keeps all three (a resume that kept only the best and the newest
# lost it).
SMALL = SMOKE.replace(train={"epochs": 3, "lr": 0.05})
POINTS = list(WRITE_POINTS)
assert POINTS == ["checksums", "best_json", "metrics_row", "saved"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run every interrupted one must end equal to."""
    r = train(SMALL, tmp_path_factory.mktemp("ref") / "run", progress=False)
    assert r["best_epoch"] == 1, "the premise: the best epoch is not the last"
    val = [h["val_loss"] for h in r["history"]]
    assert val[0] < val[2], "the premise: the second best is older than the two newest"
    return r


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def _strip(history):
    return [{k: v for k, v in h.items() if k not in ("windows_per_s", "epoch_s")}
            for h in history]


_KILL = """
import os, sys, time
sys.path.insert(0, {tests!r})
from smoke_config import SMOKE
from kagt_jax.runtime import enable_compile_cache
from kagt_jax.training.loop import TrainHooks, train

enable_compile_cache()  # the suite's cache ($KAGT_COMPILE_CACHE, tests/conftest.py), as a CLI

def hook(point, epoch):
    if point == {point!r} and epoch == {epoch}:
        time.sleep({wait})  # let orbax's background save finish (and prune) first
        os._exit(57)  # no cleanup of any kind: the process is gone

train(SMOKE.replace(train={{"epochs": 3, "lr": 0.05}}), {wd!r}, progress=False,
      hooks=TrainHooks(after_write=hook))
"""


def _kill_at(wd, point, epoch, wait=0.0):
    """Train ``SMALL`` into ``wd`` in a child process that dies (``os._exit``) right after
    ``point`` of ``epoch``: no ``finally``, no commit, orbax's threads cut off."""
    code = _KILL.format(tests=str(REPO / "tests"), point=point, epoch=epoch, wait=wait,
                        wd=str(wd))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=REPO, timeout=600)
    assert out.returncode == 57, out.stderr[-2000:]


@pytest.mark.parametrize("point,wait", [(p, 0.0) for p in POINTS] + [("saved", 3.0)],
                         ids=POINTS + ["saved-and-finalized"])
def test_a_kill_at_any_write_resumes_to_the_uninterrupted_run(tmp_path, reference, point,
                                                              wait):
    wd = tmp_path / "run"
    _kill_at(wd, point, 2, wait)  # epoch 2: the best (1) is older than the newest
    if point == "saved" and wait:  # the case orbax's policy is chosen for: epoch 2 saved
        run = RunDir(wd)  # and pruned by, but not committed
        assert 2 in run.all_epochs() and 2 not in run.epochs()
        run.close()
    r = train(SMALL, wd, resume=True, progress=False)
    for x, y in zip(_leaves(reference["state"]), _leaves(r["state"]), strict=True):
        np.testing.assert_array_equal(x, y)
    run = RunDir(wd)
    assert _strip(run.read_history()) == _strip(reference["history"])  # no lost row
    best = run.read_best()
    assert best["epoch"] == reference["best_epoch"]
    assert run.epochs() == RunDir(reference["workdir"]).epochs() == [0, 1, 2]
    assert sorted(p.name for p in (wd / "checksums").iterdir()) == ["0.json", "1.json",
                                                                      "2.json"]


def test_damaged_checkpoint_is_refused_by_name_and_the_best_is_offered(tmp_path):
    wd = tmp_path / "run"
    train(SMALL, wd, progress=False)
    run = RunDir(wd)
    e = run.latest_epoch()
    assert e == 2 and run.read_best()["epoch"] == 1
    files = sorted(p for p in (wd / "checkpoints" / str(e)).rglob("*") if p.is_file()
                   and p.stat().st_size > 64)
    f = files[-1]
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x10  # one bit
    f.write_bytes(bytes(b))
    with pytest.raises(CheckpointError, match=rf"checkpoints/{e} is damaged") as ei:
        train(SMALL, wd, resume=True, progress=False)
    assert "--resume-from best" in str(ei.value)
    # The evaluation path verifies the best checkpoint the same way.
    fb = sorted(p for p in (wd / "checkpoints" / "1").rglob("*") if p.is_file()
                and p.stat().st_size > 64)[-1]
    fb.write_bytes(fb.read_bytes()[:-3] + b"xyz")
    from kagt_jax.training.rundir import load_run_variables

    with pytest.raises(CheckpointError, match="checkpoints/1 is damaged"):
        load_run_variables(wd)


def test_resume_from_best_when_latest_is_damaged(tmp_path, reference):
    wd = tmp_path / "run"
    train(SMALL, wd, progress=False)
    (wd / "checksums" / "2.json").write_text('{"x": "0"}')
    r = train(SMALL, wd, resume=True, resume_from="best", progress=False)
    assert r["best_epoch"] == reference["best_epoch"] == 1
    for x, y in zip(_leaves(reference["state"]), _leaves(r["state"]), strict=True):
        np.testing.assert_array_equal(x, y)  # epoch 2 trained again from epoch 1


def test_resume_refuses_a_folder_without_what_it_needs(tmp_path):
    wd = tmp_path / "run"
    two = SMALL.replace(train={"epochs": 2})
    train(two, wd, progress=False)
    with pytest.raises(FileExistsError, match="--resume"):  # a run there: resume or elsewhere
        train(two, wd, progress=False)
    import shutil

    shutil.rmtree(wd / "checkpoints")
    with pytest.raises(CheckpointError, match="holds no committed checkpoint") as ei:
        train(two, wd, resume=True, progress=False)
    assert "new --workdir" in str(ei.value)
    with pytest.raises(CheckpointError, match="no config.json"):
        train(SMALL, tmp_path / "empty", resume=True, progress=False)
    assert not (tmp_path / "empty").exists()  # a refused resume leaves no folder behind
    assert len(RunDir(wd).read_history()) == 2  # nothing was rewritten


def test_a_format_2_folder_is_refused_until_migrated_then_read_and_resumed(tmp_path, reference):
    """A folder written before the one-manager layout (``ckpt/latest``, ``ckpt/best``, one
    checksum per checkpoint, format 2) is refused with the command that migrates it;
    ``scripts/migrate_runs.py`` moves it into today's, which evaluates and resumes as the
    folder it came from."""
    import hashlib
    import shutil

    import orbax.checkpoint as ocp

    from kagt_jax.training.rundir import load_run_variables

    src = tmp_path / "new"
    train(SMALL, src, progress=False, stop_after=2)
    run = RunDir(src)
    wd = tmp_path / "old"
    wd.mkdir()
    for f in ("config.json", "metrics.jsonl", "best.json"):
        shutil.copyfile(src / f, wd / f)
    fmt = json.loads((src / "format.json").read_text())
    (wd / "format.json").write_text(json.dumps({**fmt, "format": 2}))
    (wd / "checksums").mkdir()
    for which, e in (("latest", 1), ("best", 1)):
        _, state = run.restore(reference["state"], e)
        d = wd / "ckpt" / which / str(e)
        with ocp.StandardCheckpointer() as ck:
            ck.save(d / "default", state)
        sums = {str(p.relative_to(d)): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(d.rglob("*")) if p.is_file()}
        (wd / "checksums" / f"{which}-{e}.json").write_text(json.dumps(sums))
    run.close()
    with pytest.raises(CheckpointError, match="migrate_runs.py"):
        load_run_variables(wd)
    with pytest.raises(CheckpointError, match="migrate_runs.py"):
        train(SMALL, wd, resume=True, progress=False)
    script = Path(__file__).resolve().parents[2] / "scripts" / "migrate_runs.py"
    subprocess.run([sys.executable, str(script), str(wd)], check=True, capture_output=True)
    assert not (wd / "ckpt").exists() and RunDir(wd).format_version() == 3
    _, v_old = load_run_variables(wd)
    _, v_new = load_run_variables(src)
    for x, y in zip(_leaves(v_old), _leaves(v_new), strict=True):
        np.testing.assert_array_equal(x, y)
    r = train(SMALL, wd, resume=True, progress=False)
    for x, y in zip(_leaves(reference["state"]), _leaves(r["state"]), strict=True):
        np.testing.assert_array_equal(x, y)
    assert RunDir(wd).epochs() == [1, 2]


def test_one_trainer_per_folder(tmp_path):
    run = RunDir(tmp_path / "run")
    run.lock()
    try:
        with pytest.raises(RunLocked, match=r"pid \d+"):
            train(SMALL, tmp_path / "run", progress=False)
        code = ("import sys; from kagt_jax.training.rundir import RunDir, RunLocked\n"
                f"r = RunDir({str(tmp_path / 'run')!r})\n"
                "try:\n    r.lock()\nexcept RunLocked as e:\n    print(e); sys.exit(7)\n")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             cwd=REPO, timeout=120)
        assert out.returncode == 7 and "in use by another trainer" in out.stdout
    finally:
        run.unlock()
    # A holder that dies (even by kill -9) leaves no stale lock.
    p = subprocess.Popen([sys.executable, "-c",
                          "import time; from kagt_jax.training.rundir import RunDir; "
                          f"r = RunDir({str(tmp_path / 'run2')!r}); r.lock(); print('locked', "
                          "flush=True); time.sleep(60)"], stdout=subprocess.PIPE, text=True,
                         cwd=REPO)
    assert p.stdout.readline().strip() == "locked"
    with pytest.raises(RunLocked):
        RunDir(tmp_path / "run2").lock()
    p.kill()
    p.wait()
    r2 = RunDir(tmp_path / "run2")
    r2.lock()
    r2.unlock()


@pytest.mark.parametrize("section,key,value,msg", [
    ("train", "epochs", 0, "train.epochs must be"),
    ("train", "epochs", "ten", "epochs: must be a whole number"),
    ("train", "batch_size", 0, "train.batch_size must be"),
    ("train", "checkpoint_every", 0, "train.checkpoint_every must be"),
    ("train", "max_train_windows", -5, "train.max_train_windows must be"),
    ("train", "alpha", -1.0, "train.alpha must be"),
    ("train", "lr", 0.0, "train.lr must be"),
    ("model", "bn_momentum", 1.5, "model.bn_momentum must be"),
    ("data", "buckets", [8, 4], "data.buckets must be"),
])
def test_bad_config_values_are_named(section, key, value, msg):
    with pytest.raises(ValueError, match=msg):
        config_from_dict({section: {key: value}})


def test_nan_alpha_is_refused_before_training():
    with pytest.raises(ValueError, match="train.alpha must be a finite number"):
        validate(SMALL.replace(train={"alpha": float("nan")}))


def test_run_config_json_is_validated_when_read(tmp_path):
    wd = tmp_path / "run"
    wd.mkdir()
    (wd / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="config.json"):
        RunDir(wd).read_config()
    cfg = SMALL.to_dict()
    cfg["model"]["feat"] = "five"
    (wd / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="feat: must be a whole number"):
        RunDir(wd).read_config()


def test_values_that_overflow_float32_are_refused():
    with pytest.raises(DataError, match=r"f.txt:2: .*float32"):
        parse_trajectory_text("10 1 1.0 2.0\n10 2 1e39 2.0\n", "f.txt")


def test_encoding_errors_name_file_and_line_and_a_bom_is_accepted(tmp_path):
    f = tmp_path / "bom.txt"
    f.write_bytes(b"\xef\xbb\xbf10\t1\t1.0\t2.0\n20\t1\t1.5\t2.5\n")
    assert read_trajectory_file(f).shape == (2, 4)
    g = tmp_path / "latin.txt"
    g.write_bytes(b"10 1 1.0 2.0\n20 1 1.5 2.5\n# caf\xe9\n")
    with pytest.raises(DataError, match=r"latin.txt:3: not UTF-8"):
        read_trajectory_file(g)


def test_a_frame_off_the_grid_is_warned_about_by_line():
    text = "".join(f"{f} 1 {f / 10} 0.0\n" for f in range(0, 200, 10)) + "170.5 2 1.0 1.0\n"
    with pytest.warns(UserWarning, match=r"g.txt:21: frame 170.5 is off the file's grid"):
        parse_trajectory_text(text, "g.txt")


def test_an_inconsistent_cache_entry_is_rebuilt(tmp_path, monkeypatch):
    from kagt_jax.data import load_split

    monkeypatch.setenv("KAGT_CACHE_DIR", str(tmp_path))
    good = load_split("eth", "test")
    entry = next(tmp_path.glob("eth-test-*.npz"))
    with np.load(entry) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["counts"] = arrays["counts"][:-1]  # loads fine, does not fit together
    np.savez(entry, **arrays)
    again = load_split("eth", "test")
    assert again.num_windows == good.num_windows
    np.testing.assert_array_equal(again.pos, good.pos)


def test_data_warnings_survive_the_cache(tmp_path, monkeypatch):
    from kagt_jax.data import DataWarning, load_split

    monkeypatch.setenv("KAGT_CACHE_DIR", str(tmp_path / "cache"))
    for where in ("a", "b"):  # the same content in two places: one cache entry
        d = tmp_path / where / "eth" / "test"
        d.mkdir(parents=True)
        rows = "".join(f"{f} {p} {f / 10 + p} {p}.0\n" for f in range(0, 400, 10)
                       for p in (1, 2))
        (d / "x.txt").write_text(rows + "155 3 1.0 1.0\n")
        with pytest.warns(DataWarning, match=rf"{where}/eth/test/x.txt:81: frame 155"):
            load_split("eth", "test", data_root=tmp_path / where)
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 1


# ----------------------------------------------------------------------------- issue 20


def test_positions_beyond_the_bound_name_file_and_line(tmp_path):
    from kagt_jax.data import DataError, read_trajectory_file

    f = tmp_path / "far.txt"
    f.write_text("9750\t180.0\t1.0\t-6.7\n9760\t180.0\t1e30\t-6.7\n")
    with pytest.raises(DataError, match=r"far.txt:2: position beyond 1e\+07 m.*unit"):
        read_trajectory_file(f)
    f.write_text("9750\t180.0\t532000.5\t5.2e9\n")  # UTM in millimetres
    with pytest.raises(DataError, match=r"far.txt:1: position beyond"):
        read_trajectory_file(f)
    f.write_text("9750\t180.0\t532000.5\t5.2e6\n")  # UTM in metres: the windows' origins
    assert read_trajectory_file(f).shape == (1, 4)  # keep its precision (tests/lib/test_origin.py)


def test_a_non_finite_metric_names_scene_file_and_window():
    from kagt_jax.data import load_split
    from kagt_jax.evaluation.evaluate import NonFiniteMetric, _check_finite

    s = load_split("hotel", "test")
    mask = np.zeros((2, 4), np.float32)
    mask[:, :2] = 1
    out = {"ade": np.ones((2, 4)), "fde": np.ones((2, 4))}
    _check_finite(out, mask, np.array([5, 6]), s, "hotel")  # finite: no error
    out["fde"][1, 1] = np.inf
    out["ade"][1, 3] = np.nan  # a padded slot: ignored
    with pytest.raises(NonFiniteMetric, match=r"hotel: non-finite fde \(inf\) for pedestrian "
                                              r"slot 1 of window 6 \(file .*\.txt"):
        _check_finite(out, mask, np.array([5, 6]), s, "hotel")


def test_an_edited_config_json_is_refused_naming_what_changed(tmp_path):
    from kagt_jax.training.rundir import load_run_variables

    wd = tmp_path / "run"
    train(SMALL.replace(train={"epochs": 1}), wd, progress=False)
    load_run_variables(wd)  # as written: loads
    cfg = json.loads((wd / "config.json").read_text())
    cfg["model"]["reshape"] = "transpose"
    cfg["scene"] = "hotel"
    (wd / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match=r"edited after the run was trained: "
                                              r"model\.reshape: 'transpose' \(trained with "
                                              r"'reference'\); scene: 'hotel' \(trained with "
                                              r"'eth'\)"):
        load_run_variables(wd)


def test_a_format_record_older_than_todays_fields_still_loads(tmp_path):
    """format.json written before a field existed (the rb table runs were trained before
    data.frame_step): the missing field takes its default on both sides, and a real edit
    is still refused."""
    import shutil

    from kagt_jax.training.rundir import load_run_variables

    src = Path(__file__).resolve().parents[2] / "results" / "runs" / \
        "eth-st_graph-a0.3-s0-rb_tables"
    trained = json.loads((src / "format.json").read_text())["config"]
    assert "frame_step" not in trained["data"]  # the case this test is about
    wd = tmp_path / src.name
    shutil.copytree(src, wd)
    cfg, _ = load_run_variables(wd)
    assert cfg.data.frame_step == 1 and cfg.model.variant == "st_graph"
    edited = json.loads((wd / "config.json").read_text())
    edited["model"]["spatial_norm"] = "bn"
    (wd / "config.json").write_text(json.dumps(edited))
    with pytest.raises(CheckpointError, match=r"model\.spatial_norm: 'bn'"):
        load_run_variables(wd)


def test_a_checkpoint_without_its_checksum_is_not_loaded(tmp_path):
    import shutil

    from kagt_jax.training.rundir import load_run_variables

    wd = tmp_path / "run"
    train(SMALL.replace(train={"epochs": 1}), wd, progress=False)
    shutil.rmtree(wd / "checksums")
    with pytest.raises(CheckpointError, match=r"no checksum file.*not loaded"):
        load_run_variables(wd)


def test_a_kill_before_epoch_0_is_committed_resumes_from_epoch_0(tmp_path, reference):
    wd = tmp_path / "run"
    _kill_at(wd, "saved", 0, wait=3.0)  # epoch 0's row and checkpoint written, uncommitted
    said = []
    r = train(SMALL, wd, resume=True, progress=False, report=said.append)
    assert any("starting from epoch 0 in this folder" in m for m in said)
    for x, y in zip(_leaves(reference["state"]), _leaves(r["state"]), strict=True):
        np.testing.assert_array_equal(x, y)
    assert _strip(RunDir(wd).read_history()) == _strip(reference["history"])


def test_a_poisoned_cache_entry_is_rebuilt_with_a_warning(tmp_path):
    from kagt_jax.config import DataConfig
    from kagt_jax.data import load_split

    cfg = DataConfig(cache_dir=str(tmp_path / "cache"))
    clean = load_split("hotel", "test", cfg)
    (entry,) = (tmp_path / "cache").glob("*.npz")
    with np.load(entry) as z:
        d = {k: z[k] for k in z.files}
    orig = dict(d)
    d["pos"] = d["pos"] * 1.5  # shapes and counts still consistent, content not
    d["rel"] = d["rel"] * 1.5
    np.savez(entry, **d)
    with pytest.warns(RuntimeWarning, match="does not match its digest"):
        again = load_split("hotel", "test", cfg)
    np.testing.assert_array_equal(again.pos, clean.pos)
    with np.load(entry) as z:  # rewritten: the next load is clean and quiet
        np.testing.assert_array_equal(z["pos"], orig["pos"])


def test_eval_tables_keep_columns_apart_for_large_values():
    from kagt_jax.evaluation.tables import format_tables

    def model(v):
        d = {"ade": v, "fde": 2 * v, "mean_ade": v, "mean_fde": v, "var_ade": v, "var_fde": v,
             "nll": 1.0}
        return {"scenes": {"eth": d, "hotel": d}, "avg": d,
                "var": {k: 0.0 for k in ("ade", "fde", "mean_ade", "mean_fde")},
                "var_all": {"ade": v, "fde": v}}

    res = {"scenes": ["eth", "hotel"], "samples": 20,
           "models": {"big": model(12345.6789), "small": model(0.5)}}
    row = next(r for r in format_tables(res).splitlines() if r.startswith("big"))
    cells = row.split()
    assert cells[1:4] == ["12345.6789/24691.3578"] * 3  # ETH, HOTEL, AVG: separate columns
