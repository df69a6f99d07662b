"""The run queue on Ray (issue 22), against a real Ray instance this module starts.

The same smoke specs go through ``backend="ray"`` and the local queue: the runs finish, equal
each other epoch by epoch, a failing spec is reported with its error line, and a driver
killed mid-run takes its training process with it and resumes on the next call. Skipped
only where Ray is not installed (``.ci/run`` installs the ``cluster`` extra, so CI runs them).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kagt_jax.training.backends import pid_file_alive, process_alive, start_local_ray
from kagt_jax.training.queue import RunSpec, run_queue, status

from smoke_config import SMOKE

ray = pytest.importorskip("ray")

REPO = Path(__file__).resolve().parents[2]
SMOKE = SMOKE.replace(train={"epochs": 3})  # configs/smoke.toml's shapes, 3 epochs
TIMING = ("windows_per_s", "epoch_s", "train_s", "val_s")


@pytest.fixture(scope="module")
def cluster():
    """A two-CPU Ray instance; yields the address other drivers join it at."""
    start_local_ray(2)
    try:
        yield ray.get_runtime_context().gcs_address
    finally:
        ray.shutdown()


def _losses(run: Path) -> list[dict]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x]
    return [{k: v for k, v in r.items() if k not in TIMING and not k.endswith("_s")}
            for r in rows]


@pytest.fixture(scope="module")
def local_runs(tmp_path_factory):
    """The two smoke specs trained by the local queue (the reference)."""
    root = tmp_path_factory.mktemp("local")
    specs = [RunSpec(SMOKE, seed=0), RunSpec(SMOKE, seed=1)]
    st = run_queue(specs, root, None, workers=2, log=lambda m: None, poll_s=0.5,
                   table_every_s=None)
    assert set(st.values()) == {"done"}
    return {s.name: root / s.name for s in specs}


def test_ray_runs_equal_the_local_queue_and_a_failure_is_reported(cluster, local_runs,
                                                                   tmp_path):
    good = [RunSpec(SMOKE, seed=0), RunSpec(SMOKE, seed=1)]
    bad = RunSpec(SMOKE.replace(train={"lr": float("nan")}), seed=2)  # refused by train.py
    logs = []
    st = run_queue(good + [bad], tmp_path, None, log=logs.append, poll_s=0.5,
                   table_every_s=None, backend="ray")
    assert ray.is_initialized()  # the queue joined this instance and left it running
    assert st[good[0].name] == st[good[1].name] == "done"
    assert st[bad.name].startswith("failed: exit 2") and "train.lr must be" in st[bad.name]
    assert (tmp_path / ".queue" / f"{bad.name}.failed").is_file()
    assert any(m.startswith(f"FAILED {bad.name}") for m in logs)
    for s in good:
        got, ref = _losses(tmp_path / s.name), _losses(local_runs[s.name])
        assert len(got) == 3 and got == ref  # identical losses, epoch by epoch
        assert "[ray] node" in (tmp_path / ".queue" / f"{s.name}.log").read_text()
    # A second call skips the finished runs and retries the failed one.
    logs.clear()
    run_queue(good + [bad], tmp_path, None, log=logs.append, poll_s=0.5, table_every_s=None,
              backend="ray")
    assert logs[0].startswith("2 of 3 runs already done; 1 to run")
    assert any(m.startswith(f"start {bad.name}") for m in logs)


def test_a_killed_ray_driver_takes_its_run_along_and_the_next_call_resumes(cluster,
                                                                            local_runs,
                                                                            tmp_path):
    cfg = tmp_path / "smoke.json"
    cfg.write_text(json.dumps(SMOKE.to_dict()))
    root = tmp_path / "sweep"
    cmd = [sys.executable, str(REPO / "bin" / "sweep.py"), "--config", str(cfg),
           "--alphas", "0.3", "--seeds", "0", "--backend", "ray", "--address", cluster,
           "--root", str(root)]
    spec = RunSpec(SMOKE, seed=0)
    metrics = root / spec.name / "metrics.jsonl"
    pidf = root / ".queue" / f"{spec.name}.pid"
    drv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           start_new_session=True)
    t0 = time.time()
    while not (metrics.is_file() and metrics.read_text().count("\n") >= 1):
        assert drv.poll() is None, drv.stdout.read()
        assert time.time() - t0 < 300, "no epoch within 300 s"
        time.sleep(0.1)
    child = int(pidf.read_text().split()[1])
    os.killpg(drv.pid, signal.SIGKILL)  # the driver (and only the driver's group) dies
    drv.wait()
    t0 = time.time()
    while process_alive(child):  # Ray ends the dead driver's task; the task's child goes with it
        assert time.time() - t0 < 60, "the training process outlived its driver"
        time.sleep(0.2)
    done = metrics.read_text().count("\n")
    assert 1 <= done < 3, "the run ended before the kill: nothing was interrupted"
    assert status([spec], root)[spec.name] == f"partial (epoch {done}/3)"
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    log = (root / ".queue" / f"{spec.name}.log").read_text()
    assert ": start" in log and ": resume" in log
    assert _losses(root / spec.name) == _losses(local_runs[spec.name])


def test_pid_files_of_remote_tasks_live_by_their_heartbeat(tmp_path):
    p = tmp_path / "x.pid"
    p.write_text("some-other-node 12345")
    assert pid_file_alive(p)
    old = time.time() - 120
    os.utime(p, (old, old))
    assert not pid_file_alive(p)  # its node stopped refreshing it: gone
    p.write_text(str(os.getpid()))  # the local queue's older format: a pid of this host
    assert pid_file_alive(p)


def test_a_node_that_cannot_see_the_runs_root_fails_at_once(tmp_path):
    """The task body, as a node without the shared folder runs it: a clear error, nothing
    trained, nothing written."""
    from kagt_jax.training.backends import ray_train_task

    missing = tmp_path / "not-shared"
    with pytest.raises(RuntimeError, match="every node of the cluster shares"):
        ray_train_task(str(missing / "run"), str(missing / ".queue" / "run.config.json"),
                       str(tmp_path / "run.log"), str(tmp_path / "run.pid"), None)
    assert not missing.exists() and not (tmp_path / "run.log").exists()


def test_an_unreachable_head_address_fails_fast_with_the_fix(tmp_path):
    """Issue 35: a head address where nothing listens is refused within about 20 s with one
    line that names it and says how to start a head node (Ray itself waits for minutes);
    the same through the CLIs that take --address."""
    import socket
    import time

    from kagt_jax.training.backends import BackendError, check_reachable

    s = socket.socket()
    s.bind(("127.0.0.1", 0))  # a free port, closed again: nothing listens there
    port = s.getsockname()[1]
    s.close()
    t = time.monotonic()
    with pytest.raises(BackendError, match=rf"127\.0\.0\.1:{port}.*ray start --head"):
        check_reachable(f"127.0.0.1:{port}", timeout=3.0)
    assert time.monotonic() - t < 10
    check_reachable("auto")  # left to Ray
    r = subprocess.run([sys.executable, str(REPO / "bin" / "sweep.py"), "--scene", "hotel",
                        "--alphas", "0.3", "--seeds", "0", "--backend", "ray", "--address",
                        f"127.0.0.1:{port}", "--root", str(tmp_path / "r")],
                       capture_output=True, text=True, timeout=120,
                       env={**os.environ, "KAGT_RAY_CONNECT_TIMEOUT_S": "2"})
    assert r.returncode != 0
    assert f"cannot reach the Ray cluster at 127.0.0.1:{port}" in r.stderr
    assert "Traceback" not in r.stderr and "within 2 s" in r.stderr
