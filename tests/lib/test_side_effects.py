"""Library code leaves the process as it found it (issue 50, defect 6): importing every
module of ``kagt_jax`` (after its dependencies) touches neither ``warnings.showwarning``, nor
``XLA_FLAGS``, nor the logging configuration, and a CLI's one-line warnings end with the CLI
call."""

import importlib
import os
import pkgutil
import subprocess
import sys
import warnings

import kagt_jax
from kagt_jax.cli import run_cli


def test_importing_the_library_changes_no_process_state():
    # The dependencies first: orbax's import logs through absl before absl is set up, and
    # absl then calls logging.basicConfig() (a handler on the root logger): theirs, not ours.
    code = """
import importlib, logging, os, pkgutil, warnings
import chex, flax, jax, numpy, optax, orbax.checkpoint, scipy
before = (warnings.showwarning, os.environ.get("XLA_FLAGS"), list(logging.root.handlers),
          logging.root.level)
import kagt_jax
for m in pkgutil.walk_packages(kagt_jax.__path__, "kagt_jax."):
    importlib.import_module(m.name)
after = (warnings.showwarning, os.environ.get("XLA_FLAGS"), list(logging.root.handlers),
         logging.root.level)
assert before == after, (before, after)
print("unchanged", os.environ.get("XLA_FLAGS"))
"""
    env = {**os.environ, "XLA_FLAGS": "--xla_cpu_enable_fast_math=false"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["unchanged", "--xla_cpu_enable_fast_math=false"]


def test_every_module_imports():
    names = [m.name for m in pkgutil.walk_packages(kagt_jax.__path__, "kagt_jax.")]
    assert len(names) > 60
    for n in names:
        importlib.import_module(n)


def test_a_cli_call_restores_the_warning_handler(capsys):
    mine = warnings.showwarning

    def main(argv):
        warnings.warn("a data file has one frame twice", stacklevel=1)
        assert warnings.showwarning is not mine  # the CLI's one-line form, inside the call
        return 0

    assert run_cli(main, []) == 0
    assert "warning: a data file has one frame twice" in capsys.readouterr().err
    assert warnings.showwarning is mine
