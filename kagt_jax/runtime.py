"""Process set-up for the command-line tools, done before JAX starts its backend.

Two things are decided here, once per process:

- **CPU devices.** XLA sees one CPU device per process unless
  ``XLA_FLAGS=--xla_force_host_platform_device_count=K`` is set before the backend starts.
  ``configure(devices=K)`` sets it (keeping any other XLA flags), so one ``iid`` training run
  can split its micro-batches over the cores (``kagt_jax.training.loop.train_devices``).
  ``devices="auto"`` (``bin/train.py``'s default) sets ``auto_cpu_devices()``, two where the
  process may use two cores or more, unless the flag is set already or the backend has
  started. The default ``devices=None`` leaves the flag alone (one device, or what the user
  set).
- **The persistent compilation cache.** Compiled programs are stored on disk and reused by
  later processes (a warm ``bin/eval.py`` skips its compilation). Location:
  ``$KAGT_COMPILE_CACHE`` if set (``off``, ``0`` or ``none`` turns it off), else
  ``<data cache>/xla`` with the data cache ``$KAGT_CACHE_DIR`` or ``~/.cache/kagt-jax``
  (the folder the ETH/UCY window cache uses). The CLIs' ``--no-compile-cache`` turns it off.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from kagt_jax.errors import UserError

DEVICE_FLAG = "--xla_force_host_platform_device_count"
OFF = {"off", "0", "none", "false", "no"}


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity, e.g. one under ``taskset -c 0``)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


AUTO_MAX_DEVICES = 2  # measured on two cores only (docs/decisions.md, "Two devices")


def auto_cpu_devices() -> int:
    """The CPU devices ``"auto"`` gives a training run: ``min(2, available_cores())``. Two
    devices (one per core) train a hotel epoch in 0.77x (Base) and 0.79x (st_graph) of one
    device's time on the 2-core dev box (``bench/data_parallel.py``); more were not measured."""
    return max(1, min(AUTO_MAX_DEVICES, available_cores()))


def backend_started() -> bool:
    """Whether JAX has already created its backends (then XLA flags come too late)."""
    if "jax" not in sys.modules:  # not imported: nothing started
        return False
    # jax has no public question for this; its own function (no private attribute read)
    xb = sys.modules.get("jax._src.xla_bridge")
    check = getattr(xb, "backends_are_initialized", None)
    return bool(check()) if check is not None else True  # unknown: assume too late


def set_cpu_devices(k: int) -> None:
    """Expose ``k`` host CPU devices (replaces an earlier device-count flag in XLA_FLAGS)."""
    if k < 1:
        raise UserError(f"devices must be >= 1 (got {k})")
    if backend_started():
        raise RuntimeError("set_cpu_devices must run before JAX starts its backend")
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(DEVICE_FLAG)]
    flags.append(f"{DEVICE_FLAG}={k}")
    os.environ["XLA_FLAGS"] = " ".join(flags)


def data_cache_dir() -> Path:
    """The data cache folder: ``$KAGT_CACHE_DIR``, else ``~/.cache/kagt-jax`` (the ETH/UCY
    layout, the window cache and, by default, the compilation cache live under it)."""
    root = os.environ.get("KAGT_CACHE_DIR")
    return Path(root).expanduser() if root else Path.home() / ".cache" / "kagt-jax"


def compile_cache_dir(setting: str | os.PathLike | None = None) -> Path | None:
    """The compilation cache folder for ``setting`` (a path, ``"off"``, or None: the
    environment's ``KAGT_COMPILE_CACHE``, else ``<data cache>/xla``); None when off."""
    if setting is None:
        setting = os.environ.get("KAGT_COMPILE_CACHE")
    if setting is not None:
        s = str(setting).strip()
        return None if s.lower() in OFF or not s else Path(s).expanduser()
    return data_cache_dir() / "xla"


def enable_compile_cache(setting: str | os.PathLike | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in the folder ``compile_cache_dir(setting)``
    (every program is cached, however fast it compiled); returns the folder or None."""
    path = compile_cache_dir(setting)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:  # a read-only home: run without the cache rather than fail
        print(f"warning: compilation cache disabled ({path}: {e.strerror})", file=sys.stderr)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def configure(devices: int | str | None = None,
              compile_cache: str | os.PathLike | None = None,
              cache: bool = True) -> Path | None:
    """What every CLI calls first: ``devices`` CPU devices (None: unchanged; ``"auto"``:
    ``auto_cpu_devices()`` unless XLA_FLAGS names a count already or the backend has started)
    and the compilation cache (``cache=False`` or ``compile_cache="off"``: none). Returns the
    cache folder in use."""
    if devices == "auto":
        if not backend_started() and DEVICE_FLAG not in os.environ.get("XLA_FLAGS", ""):
            set_cpu_devices(auto_cpu_devices())
    elif devices is not None:
        set_cpu_devices(int(devices))
    return enable_compile_cache(compile_cache) if cache else None
