"""Issue 53's three injected bugs, each caught by a unit test of its own module.

Each bug is applied to a copy of the package in a temporary folder, and only the ``core``
unit tests of the module it breaks are run there (no golden, parity or end-to-end test):
the script prints the tests that failed and exits 1 if a bug passes them all.

    python scripts/injected_bugs.py
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# (name, file, original text, the bug, the module's test files)
BUGS = [
    ("FDE of the best-ADE sample instead of its own best", "kagt_jax/evaluation/metrics.py",
     "    fde = jnp.min(fde_k, axis=0)\n",
     "    fde = jnp.take_along_axis(fde_k, best[None], axis=0)[0]\n",
     ["tests/lib/test_core_metrics.py", "tests/lib/test_metrics.py",
      "tests/lib/test_field_metrics.py"]),
    ("the sign of rho flipped when drawing", "kagt_jax/model/sampling.py",
     "sigma[..., 1] * (rho * z[..., 0]", "sigma[..., 1] * (-rho * z[..., 0]",
     ["tests/lib/test_core_losses.py", "tests/lib/test_samplers.py"]),
    ("the MMD on sampled steps, not positions", "kagt_jax/model/losses.py",
     "    y = jnp.cumsum(sample_displacements(ks, out, 1)[0], axis=1)\n",
     "    y = sample_displacements(ks, out, 1)[0]\n",
     ["tests/lib/test_core_losses.py", "tests/lib/test_losses.py"]),
]


def run_one(name, path, old, new, tests) -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for d in ("kagt_jax", "tests", "configs"):
            shutil.copytree(ROOT / d, tmp / d, ignore=shutil.ignore_patterns("__pycache__"))
        shutil.copy(ROOT / "pyproject.toml", tmp)
        f = tmp / path
        text = f.read_text()
        if text.count(old) != 1:
            raise SystemExit(f"{name}: the original text is not in {path} once")
        f.write_text(text.replace(old, new))
        r = subprocess.run([sys.executable, "-m", "pytest", "-n", "0", "-p", "no:cacheprovider",
                            "-o", "pythonpath=.", "-m", "core", "-q", "-rf", *tests],
                           cwd=tmp, capture_output=True, text=True)
        return [ln.split(" ", 1)[1].split(" - ")[0] for ln in r.stdout.splitlines()
                if ln.startswith("FAILED ")]


def main() -> int:
    missed = 0
    for name, path, old, new, tests in BUGS:
        failed = run_one(name, path, old, new, tests)
        print(f"{name} ({path}): {len(failed)} failing unit tests")
        for t in failed:
            print(f"  {t}")
        missed += not failed
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
