"""Provenance: the machine, the jax version and the commit of the code this process runs.

The commit is asked of git once, on first use (``loaded_commit``), never at import: a long
job (the run queue, a study) calls it when it starts, and every later export names that
commit, even when the checkout has moved on meanwhile. Outside a git checkout (an unpacked
source archive) it is ``"unknown"``, and git's messages never reach the terminal.
"""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path

from kagt_jax.config import REPO_ROOT

_COMMIT: str | None = None


def _git_state() -> str:
    """``<short HEAD>`` (``+uncommitted-changes`` when kagt_jax/, bin/ or configs/ differ from
    it), or ``""`` outside a git checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO_ROOT,
                              capture_output=True, text=True, timeout=10)
        commit = head.stdout.strip() if head.returncode == 0 else ""
        if not commit:
            return ""
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "kagt_jax", "bin",
                                "configs"], cwd=REPO_ROOT, capture_output=True,
                               timeout=10).returncode != 0
        return commit + ("+uncommitted-changes" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def loaded_commit() -> str:
    """The commit (``""`` outside a checkout), asked of git on the first call only."""
    global _COMMIT
    if _COMMIT is None:
        _COMMIT = _git_state()
    return _COMMIT


def provenance() -> dict:
    """Machine, jax version and ``commit`` (``loaded_commit``: fixed at its first call)."""
    import jax

    return {"machine": f"{platform.machine()} {platform.node()}, "
                       f"{jax.devices()[0].platform}", "jax": jax.__version__,
            "commit": loaded_commit() or "unknown"}


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; ``platform.processor()`` elsewhere): the
    machine a benchmark or a recorded number came from (CPUs of one kind give the same
    floats; docs/decisions.md, "Tests on any CPU")."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
