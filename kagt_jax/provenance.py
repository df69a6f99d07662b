"""Provenance: the machine, the jax version and the commit of the code this process runs.

The commit is asked of git once, on first use (``loaded_commit``), never at import: a long
job (the run queue, a study) calls it when it starts, and every later export names that
commit, even when the checkout has moved on meanwhile. Outside a git checkout (an unpacked
source archive) it is ``"unknown"``, and git's messages never reach the terminal.
"""

from __future__ import annotations

import os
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
    machine a benchmark or a recorded number came from (``cpu_signature`` says which floats
    it gives; docs/decisions.md, "Tests on any CPU")."""
    return _cpuinfo().get("model name") or platform.processor() or "unknown"


def cpu_label() -> str:
    """``cpu_model`` with the CPU family, model number and the instruction set XLA targets
    (``xla_isa``), e.g. ``"AMD EPYC (family 26, model 2, AVX512)"``: one model name covers
    machines of other generations (this project's "AMD EPYC" boxes include a Zen 3 with AVX2
    only and a Zen 5 with AVX-512), whose timings do not compare. What the benchmarks record
    as ``"cpu"``."""
    sig = cpu_signature()
    if sig["family"] == "?":
        return sig["cpu"]
    return f"{sig['cpu']} (family {sig['family']}, model {sig['model']}, {sig['isa']})"


# XLA's CPU instruction sets, oldest first (the values ``--xla_cpu_max_isa`` takes), each with
# the /proc/cpuinfo flag that says a CPU has it.
_ISAS = (("SSE4_2", "sse4_2"), ("AVX", "avx"), ("AVX2", "avx2"), ("AVX512", "avx512f"))


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty where there is none)."""
    fields: dict[str, str] = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if not line.strip():
                break
            k, _, v = line.partition(":")
            fields.setdefault(k.strip(), v.strip())
    except OSError:
        pass
    return fields


def xla_isa(xla_flags: str | None = None) -> str:
    """The instruction set XLA's CPU code is built for: the CPU's newest (of ``_ISAS``), or
    the cap of ``--xla_cpu_max_isa`` in ``xla_flags`` (``$XLA_FLAGS`` by default) when older.
    ``"unknown"`` without /proc/cpuinfo and a cap."""
    flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    cap = next((f.split("=", 1)[1].upper() for f in flags.split()
                if f.startswith("--xla_cpu_max_isa=")), None)
    have = set(_cpuinfo().get("flags", "").split())
    names = [n for n, _ in _ISAS]
    native = next((n for n, flag in reversed(_ISAS) if flag in have), None)
    if native is None:
        return cap or "unknown"
    if cap in names and names.index(cap) < names.index(native):
        return cap
    return native


def cpu_signature() -> dict:
    """What decides XLA's float results on a CPU, beyond the code and jax: the architecture,
    the model name, the CPU family and model number (LLVM tunes its code to them: one AMD EPYC
    capped to AVX2 still rounds one loss differently from another that is AVX2 natively;
    docs/decisions.md, "Tests on any CPU") and the instruction set XLA targets. Two machines
    with equal signatures give the same floats bit for bit."""
    info = _cpuinfo()
    return {"machine": platform.machine(), "cpu": cpu_model(),
            "family": info.get("cpu family", "?"), "model": info.get("model", "?"),
            "isa": xla_isa()}
