"""Process set-up (compilation cache, CPU devices) and the run queue's bookkeeping."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from kagt_jax import runtime
from kagt_jax.config import Config
from kagt_jax.training.queue import RunSpec, run_queue, status, status_table

from smoke_config import SMOKE

# The queue is tested, not the model: the suite's cheapest programs (the Base without the
# MMD on smoke.toml's shapes, as tests/repro/test_results.py), one epoch.
QUEUE_RUN = SMOKE.replace(model={"variant": "base"}, train={"epochs": 1, "alpha": 0.0})

REPO = Path(__file__).resolve().parents[2]


def test_compile_cache_dir_follows_env_and_turns_off(monkeypatch, tmp_path):
    monkeypatch.delenv("KAGT_COMPILE_CACHE", raising=False)
    monkeypatch.setenv("KAGT_CACHE_DIR", str(tmp_path / "data-cache"))
    assert runtime.compile_cache_dir() == tmp_path / "data-cache" / "xla"
    monkeypatch.setenv("KAGT_COMPILE_CACHE", str(tmp_path / "xla"))
    assert runtime.compile_cache_dir() == tmp_path / "xla"
    for off in ("off", "0", "none", "OFF", ""):
        monkeypatch.setenv("KAGT_COMPILE_CACHE", off)
        assert runtime.compile_cache_dir() is None
    assert runtime.compile_cache_dir(tmp_path / "x") == tmp_path / "x"


def test_cpu_devices_flag_is_merged_and_refused_late(monkeypatch):
    import jax

    jax.devices()  # the backend is up in this process
    with pytest.raises(RuntimeError, match="before JAX starts"):
        runtime.set_cpu_devices(2)
    with pytest.raises(ValueError):
        runtime.set_cpu_devices(0)
    code = ("import os; from kagt_jax import runtime; runtime.set_cpu_devices(2); "
            "print(os.environ['XLA_FLAGS']); import jax; print(len(jax.devices()))")
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_use_thunk_runtime=true "
               "--xla_force_host_platform_device_count=5")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=REPO, timeout=120)
    flags, n = out.stdout.split("\n")[:2]
    assert flags.split() == ["--xla_cpu_use_thunk_runtime=true",
                             "--xla_force_host_platform_device_count=2"]
    assert n == "2"


def test_auto_devices_follow_the_cores_the_process_may_use(monkeypatch):
    """``"auto"`` (bin/train.py's default): two CPU devices where the process may use two
    cores, one under ``taskset -c 0``, one for batching other than iid; a user's count is kept."""
    import jax

    from kagt_jax.training import steps

    monkeypatch.setattr(steps, "auto_cpu_devices", lambda: 2)
    assert len(steps.train_devices(Config(), "auto")) == min(2, len(jax.local_devices()))
    assert len(steps.train_devices(Config().replace(train={"batching": "epoch"}), "auto")) == 1
    assert len(steps.train_devices(Config())) == 1  # the Python API's default
    monkeypatch.setattr(steps, "auto_cpu_devices", lambda: 1)
    assert len(steps.train_devices(Config(), "auto")) == 1
    with pytest.raises(ValueError, match="'auto'"):
        steps.train_devices(Config(), "two")
    monkeypatch.setattr(runtime, "available_cores", lambda: 1)
    assert runtime.auto_cpu_devices() == 1
    monkeypatch.setattr(runtime, "available_cores", lambda: 16)
    assert runtime.auto_cpu_devices() == 2  # measured on two cores only
    code = ("import os; from kagt_jax import runtime; runtime.configure(devices='auto', "
            "cache=False); print(os.environ.get('XLA_FLAGS', ''))")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = lambda pre, e: subprocess.run(pre + [sys.executable, "-c", code], capture_output=True,
                                        text=True, env=e, cwd=REPO, timeout=120).stdout.strip()
    want = f"{runtime.DEVICE_FLAG}={min(2, runtime.available_cores())}"
    assert run([], env) == want
    if shutil.which("taskset"):
        assert run(["taskset", "-c", "0"], env) == f"{runtime.DEVICE_FLAG}=1"
    kept = dict(env, XLA_FLAGS=f"{runtime.DEVICE_FLAG}=3")
    assert run([], kept) == f"{runtime.DEVICE_FLAG}=3"


def test_train_cli_devices_argument():
    from kagt_jax.commands.train import parse_args

    assert parse_args([]).devices == "auto"
    assert parse_args(["--devices", "2"]).devices == 2
    for bad in ("0", "two"):
        with pytest.raises(SystemExit):
            parse_args(["--devices", bad])


def test_warm_eval_process_uses_the_compile_cache(tmp_path):
    """A second bin/eval.py process finds its programs in the persistent cache."""
    env = dict(os.environ, KAGT_COMPILE_CACHE=str(tmp_path / "xla"))
    cmd = [sys.executable, str(REPO / "bin" / "eval.py"), "--scene", "eth", "--samples", "5",
           "--no-baselines"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stderr
    files = sorted(p.name for p in (tmp_path / "xla").iterdir())
    for program in ("jit_fwd-", "jit_score-"):  # the model's forward pass and its scoring
        assert any(f.startswith(program) for f in files), files
    second = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert second.returncode == 0
    assert sorted(p.name for p in (tmp_path / "xla").iterdir()) == files  # nothing new
    table = lambda s: [x for x in s.splitlines() if x.startswith("social-stgcnn")]
    assert table(first.stdout) == table(second.stdout)
    off = subprocess.run(cmd + ["--no-compile-cache"], capture_output=True, text=True,
                         env=dict(env, KAGT_COMPILE_CACHE=str(tmp_path / "other")), timeout=600)
    assert off.returncode == 0 and not (tmp_path / "other").exists()


def test_run_queue_records_failures_and_status(tmp_path):
    good = QUEUE_RUN
    bad = good.replace(train={"lr": float("nan")})  # refused by bin/train.py's validation
    specs = [RunSpec(good, seed=0), RunSpec(bad, seed=1)]
    assert set(status(specs, tmp_path).values()) == {"queued"}
    logs = []
    st = run_queue(specs, tmp_path, None, workers=2, log=logs.append, poll_s=0.5,
                   table_every_s=None)
    assert st[specs[0].name] == "done"
    assert st[specs[1].name].startswith("failed: exit 2") and "train.lr must be" in \
        st[specs[1].name]
    table = status_table(st)
    assert "1 done" in table and "1 failed" in table
    # A second call skips the finished run and retries the failed one.
    logs.clear()
    run_queue(specs, tmp_path, None, workers=1, log=logs.append, poll_s=0.5, table_every_s=None)
    assert logs[0].startswith("1 of 2 runs already done")
    assert json.loads((tmp_path / specs[0].name / "best.json").read_text())["epoch"] == 0
    # `bin/eval.py --run <root>/*` must see only run folders: the queue's logs, pids and
    # failure markers live in <root>/.queue (the refused run leaves no folder).
    shell_glob = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert shell_glob == [specs[0].name]  # what a shell's <root>/* expands to
    assert (tmp_path / ".queue" / f"{specs[0].name}.log").is_file()
    assert (tmp_path / ".queue" / f"{specs[1].name}.failed").is_file()
    # status() of a root that does not exist reads nothing and creates nothing
    assert status(specs, tmp_path / "nothing") == dict.fromkeys(st, "queued")
    assert not (tmp_path / "nothing").exists()


def test_run_queue_skips_a_run_another_queue_is_training(tmp_path):
    """A run whose pid file names a live process (here: this test's) is left alone; the
    other run is trained."""
    good = QUEUE_RUN
    busy, free = RunSpec(good, seed=4), RunSpec(good, seed=5)
    (tmp_path / ".queue").mkdir()
    (tmp_path / ".queue" / f"{busy.name}.pid").write_text(str(os.getpid()))
    logs = []
    st = run_queue([busy, free], tmp_path, None, workers=1, log=logs.append, poll_s=0.5,
                   table_every_s=None)
    assert st[free.name] == "done"
    assert st[busy.name].startswith("running")
    assert not (tmp_path / busy.name).exists()  # never started here
    assert any(m.startswith(f"skip {busy.name}: running") for m in logs)


def test_ray_backend_without_ray_is_a_clear_error(monkeypatch, tmp_path, capsys):
    import kagt_jax.commands.sweep as sweep_cli

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    from kagt_jax.training.backends import BackendError

    with pytest.raises(BackendError, match=r"pip install -e '\.\[cluster\]'"):
        run_queue([RunSpec(Config(scene="eth"), seed=0)], tmp_path, None, log=lambda m: None,
                  backend="ray")
    assert sweep_cli.main(["--scene", "eth", "--alphas", "0", "--address", "auto",
                           "--root", str(tmp_path)]) == 2
    assert "--address needs --backend ray" in capsys.readouterr().err
    assert not (tmp_path / "eth-kagt-a0-s0").exists()
