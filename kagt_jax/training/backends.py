"""Where the run queue's training processes run: this machine's cores, or a Ray cluster.

The run queue (``kagt_jax.training.queue.run_queue``) decides *what* to train (skip the
finished, resume the interrupted, record the failed); a backend decides *where*. Each run is
the same ``bin/train.py`` command on either backend, so a run's numbers do not depend on it
(tested: ``tests/lib/test_ray_backend.py``). Declared in ``BACKENDS``:

- ``local`` (the default): ``workers`` processes on this machine, each pinned to one core
  (``taskset``).
- ``ray``: each run is one Ray task asking for one CPU (``cpus_per_run``) and, where the
  cluster has GPUs, one GPU (``gpus_per_run``; the task's ``CUDA_VISIBLE_DEVICES`` is Ray's).
  ``address``: ``None`` starts a Ray instance on this machine with ``workers`` CPUs;
  ``"auto"`` joins the cluster this machine belongs to (``ray start``); ``"HOST:PORT"`` a
  head elsewhere. As many runs go at once as the cluster has CPUs (read again at every
  start, so nodes that join later are used). The task runs ``bin/train.py`` as a child
  process on its node, pinned to a core of that node no other kagt-jax task holds (a file
  lock under the node's temp folder), and the child dies with the task (Linux
  ``PR_SET_PDEATHSIG``).

  Run folders and logs live under the queue's ``runs_root``, which **every node must see at
  the same path** (a shared file system: NFS, Lustre, a cloud file share). A task that cannot
  see it fails at once with a message that says so, before any training. Each node needs the
  same kagt-jax checkout and Python environment (``ray start`` run from that venv), and the
  data under the same path (or ``$KAGT_DATA_ROOT``, passed on with the queue's ``env``).
  A task lost with its node is retried by Ray (``max_retries``) and resumes from the run's
  latest checkpoint on the shared folder.

Interface (what a new backend provides): ``capacity() -> int`` (runs at once now),
``start(name, workdir, spec_file, log_path, pid_path, env) -> handle``,
``poll(handle) -> None | (returncode, error or None)``, ``close()``.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from kagt_jax.errors import UserError
from kagt_jax.registry import Registry
from kagt_jax.runtime import available_cores

HEARTBEAT_S = 10.0  # a remote task refreshes its pid file this often ...
STALE_S = 60.0  # ... and one older than this names a task that is gone


def train_command(workdir: Path, spec_file: Path, core: int | None) -> list[str]:
    """The training command of one run (``python -m kagt_jax.commands.train``, what
    ``bin/train.py`` and ``kagt-train`` run, so an installed package needs no checkout) on
    one device, whatever the worker's cores, so a run's rounding does not depend on the
    queue's size (the queue's workers fill the cores instead; "auto" would give an unpinned
    single worker two devices):
    ``--resume`` where the folder has a latest checkpoint; a folder that never got one is
    removed (the run starts over). Paths are made absolute (the child may run elsewhere)."""
    workdir, spec_file = Path(workdir).resolve(), Path(spec_file).resolve()
    cmd = [sys.executable, "-m", "kagt_jax.commands.train", "--config", str(spec_file),
           "--workdir", str(workdir), "--quiet", "--devices", "1"]
    if (workdir / "checkpoints").is_dir():
        cmd.append("--resume")
    elif workdir.exists():
        shutil.rmtree(workdir)  # started but never checkpointed: start over
    if core is not None and shutil.which("taskset"):
        cmd = ["taskset", "-c", str(core)] + cmd
    return cmd


def pid_line(pid: int) -> str:
    """A pid file's text: ``<host> <pid>`` (the host tells a remote task from a local one)."""
    return f"{socket.gethostname()} {pid}"


def pid_file_alive(path: Path) -> bool:
    """Whether the pid file names a live training process: on this host, the process
    exists; on another host (a Ray node), the file was refreshed within ``STALE_S``. An
    older file holding only a pid counts as this host's."""
    try:
        parts = path.read_text().split()
        mtime = path.stat().st_mtime
    except OSError:
        return False
    if not parts:
        return False
    host, pid = (parts[0], parts[1]) if len(parts) >= 2 else (socket.gethostname(), parts[0])
    if host != socket.gethostname():
        return time.time() - mtime < STALE_S
    return process_alive(pid)


def process_alive(pid) -> bool:
    """Whether the process ``pid`` of this host runs (a zombie, ended but not yet reaped by
    its parent, does not)."""
    try:
        os.kill(int(pid), 0)
    except (OSError, ValueError):
        return False
    try:
        with open(f"/proc/{int(pid)}/stat") as f:
            return f.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
        return True  # no /proc (not Linux): the signal check is all there is


class LocalBackend:
    """``workers`` ``bin/train.py`` processes on this machine, each pinned to its own core."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = max(1, int(workers))
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        self._cores = cores if self.workers > 1 else []  # one worker: leave it unpinned
        self._free = list(range(self.workers))

    def capacity(self) -> int:
        return self.workers

    def start(self, name, workdir, spec_file, log_path, pid_path, env):
        slot = self._free.pop(0)
        core = self._cores[slot % len(self._cores)] if self._cores else None
        logf = open(log_path, "a")
        p = subprocess.Popen(train_command(workdir, spec_file, core), stdout=logf,
                             stderr=subprocess.STDOUT,
                             env={**os.environ, **env} if env else None)
        Path(pid_path).write_text(pid_line(p.pid))
        return (p, slot, core, logf)

    def poll(self, handle):
        p, slot, _, logf = handle
        if p.poll() is None:
            return None
        logf.close()
        self._free.append(slot)
        return p.returncode, None

    def location(self, handle) -> str:
        return "" if handle[2] is None else f" on core {handle[2]}"

    def close(self):
        pass


# ---- Ray ------------------------------------------------------------------------------

def _die_with_parent() -> None:  # pragma: no cover - runs in the forked child
    """``preexec_fn``: the child gets SIGTERM when the task's process ends (Linux)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@contextlib.contextmanager
def _node_core():
    """A core of this node that no other kagt-jax task on it holds (``None`` when every
    allowed core is taken, or without ``fcntl``): an exclusive ``flock`` on
    ``<tmp>/kagt-jax-cores/<core>.lock`` for as long as the run trains."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield None
        return
    d = Path(tempfile.gettempdir()) / "kagt-jax-cores"
    d.mkdir(parents=True, exist_ok=True)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    for c in cores:
        f = open(d / f"{c}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        try:
            yield c
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
            f.close()
        return
    yield None


def ray_train_task(workdir: str, spec_file: str, log_path: str, pid_path: str,
                   env: dict | None) -> int:
    """The body of one Ray task: train one run on this node; returns the exit code.

    Raises (the queue records the message) when the node cannot see the runs folder."""
    workdir, spec_file = Path(workdir), Path(spec_file)
    host = socket.gethostname()
    if not spec_file.is_file():
        raise RuntimeError(f"node {host} cannot see {spec_file}: the runs root must be a "
                           "folder every node of the cluster shares, at the same path")
    with _node_core() as core, open(log_path, "a") as logf:
        cmd = train_command(workdir, spec_file, core)
        logf.write(f"[ray] node {host}" + (f", core {core}" if core is not None else "")
                   + (": resume" if "--resume" in cmd else ": start") + "\n")
        logf.flush()
        p = subprocess.Popen(cmd, stdout=logf,
                             stderr=subprocess.STDOUT,
                             env={**os.environ, **(env or {})}, preexec_fn=_die_with_parent)
        beat = 0.0
        while p.poll() is None:
            if time.time() - beat >= HEARTBEAT_S:
                Path(pid_path).write_text(pid_line(p.pid))
                beat = time.time()
            time.sleep(0.5)
    return p.returncode


class BackendError(UserError):
    """A backend that cannot start: Ray not installed, a cluster that cannot be reached."""


def _ray():
    try:
        import ray
    except ImportError:
        raise BackendError("the ray backend needs Ray: pip install -e '.[cluster]' "
                           "(or use --backend local)") from None
    return ray


def start_local_ray(num_cpus: int | None = None):
    """A Ray instance on this machine with ``num_cpus`` CPUs, its workers at normal priority.

    Ray starts its workers at niceness 15 unless told otherwise (``RAY_worker_niceness``),
    and a training child inherits it: beside other work (here: another training process per
    core) such a run got about 3% of a core, so a 2-epoch smoke run took minutes. On a
    cluster, start the nodes with ``RAY_worker_niceness=0 ray start ...`` for the same
    reason (README, "Studies on a cluster")."""
    ray = _ray()
    os.environ.setdefault("RAY_worker_niceness", "0")
    return ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)


CONNECT_TIMEOUT_S = 20.0  # how long a head address may stay silent before we give up
CONNECT_TIMEOUT_ENV = "KAGT_RAY_CONNECT_TIMEOUT_S"  # overrides it (e.g. a slow VPN: 60)


def check_reachable(address: str, timeout: float | None = None) -> None:
    """A ``BackendError`` within ``timeout`` seconds (None: ``$KAGT_RAY_CONNECT_TIMEOUT_S``,
    else ``CONNECT_TIMEOUT_S``) unless something listens at a Ray head address
    ``host:port`` (or ``ray://host:port``): ``ray.init`` itself retries an unreachable head
    for minutes. ``auto`` and names without a port are left to Ray (it answers at once when
    there is no local cluster)."""
    import socket
    import time

    if timeout is None:
        env = os.environ.get(CONNECT_TIMEOUT_ENV, "").strip()
        try:
            timeout = float(env) if env else CONNECT_TIMEOUT_S
        except ValueError:
            raise BackendError(f"${CONNECT_TIMEOUT_ENV} must be a number of seconds, got "
                               f"{env!r}") from None

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit() or not host:
        return
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, int(port)), timeout=min(5.0, timeout)):
                return
        except OSError as e:
            last = e
            time.sleep(min(1.0, max(deadline - time.monotonic(), 0.0)))
    why = getattr(last, "strerror", None) or type(last).__name__
    raise BackendError(f"cannot reach the Ray cluster at {address}: nothing answered on "
                       f"{host}:{port} within {timeout:.0f} s ({why}). Start a head node with "
                       "'ray start --head' on that machine and pass its address "
                       "(--address HOST:6379), or --address auto on a node of the cluster "
                       "(README: 'Studies on a cluster')")


class RayBackend:
    """Each run is a Ray task (one CPU; one GPU where the cluster has GPUs)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 cpus_per_run: float = 1.0, gpus_per_run: float | None = None,
                 max_retries: int = 2):
        if address not in (None, "", "local"):
            check_reachable(address)  # before importing Ray: a typo answers in seconds
        ray = self.ray = _ray()
        self._own = False
        if not ray.is_initialized():
            try:
                if address in (None, "", "local"):
                    start_local_ray(workers)
                else:
                    ray.init(address=address, log_to_driver=False)
            except (ConnectionError, RuntimeError) as e:
                first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
                raise BackendError(f"cannot reach the Ray cluster at {address}: {first} (start "
                                   "one with 'ray start --head', README: 'Studies on a "
                                   "cluster')") from None
            self._own = True
        self.workers = workers
        if gpus_per_run is None:
            gpus_per_run = 1.0 if ray.cluster_resources().get("GPU", 0) >= 1 else 0.0
        self.cpus_per_run, self.gpus_per_run = cpus_per_run, gpus_per_run
        self._task = ray.remote(ray_train_task).options(
            num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=max_retries,
            retry_exceptions=False)
        self._pids: dict = {}

    def capacity(self) -> int:
        res = self.ray.cluster_resources()
        n = int(res.get("CPU", 0) // max(self.cpus_per_run, 1e-9))
        if self.gpus_per_run:
            n = min(n, int(res.get("GPU", 0) // self.gpus_per_run))
        return max(1, n if self.workers is None else min(n, self.workers))

    def start(self, name, workdir, spec_file, log_path, pid_path, env):
        # The pid file names the task until its node writes the child's pid into it, so
        # another queue on the same folder sees the run as running from now on.
        Path(pid_path).write_text(f"ray-task:{name} 0")
        ref = self._task.remote(str(workdir), str(spec_file), str(log_path), str(pid_path),
                                env)
        self._pids[ref] = Path(pid_path)
        return ref

    def poll(self, handle):
        ready, _ = self.ray.wait([handle], timeout=0)
        if not ready:
            pid = self._pids.get(handle)
            with contextlib.suppress(OSError):  # still waiting for a node: keep it fresh
                if pid is not None and pid.read_text().startswith("ray-task:"):
                    os.utime(pid)
            return None
        self._pids.pop(handle, None)
        try:
            return int(self.ray.get(handle)), None
        except Exception as e:  # the task failed on its node (or the node was lost)
            msg = str(e).strip().splitlines()
            return -1, (msg[-1] if msg else type(e).__name__)[:200]

    def location(self, handle) -> str:
        return " on ray"

    def close(self):
        if self._own:
            self.ray.shutdown()


BACKENDS = Registry("backend")
BACKENDS.register("local", LocalBackend, label="this machine's cores (one process per core)")
BACKENDS.register("ray", RayBackend, label="a Ray cluster (one task per run)")


def make_backend(name: str = "local", workers: int | None = None, address: str | None = None,
                 **kw):
    """The backend ``name`` of ``BACKENDS`` (``address`` and ``kw`` are Ray's)."""
    cls = BACKENDS[name].fn
    if cls is LocalBackend:
        if address is not None:
            raise UserError("--address needs --backend ray")
        return LocalBackend(workers or available_cores())
    return cls(workers=workers, address=address, **kw)
