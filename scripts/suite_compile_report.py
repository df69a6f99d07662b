"""Where the test suite's time goes in JAX: tracing, lowering and XLA compiles per test file
(issue 52, item 4), from a suite run with ``KAGT_TEST_COMPILE_REPORT=DIR`` (tests/conftest.py
records jax.monitoring's compile durations per test, one JSON per xdist worker).

    KAGT_TEST_COMPILE_REPORT=/tmp/cr python -m pytest --durations=0 > /tmp/suite.log
    python scripts/suite_compile_report.py /tmp/cr [--durations /tmp/suite.log] [--top 25]

Prints the files by their compile seconds (XLA's backend compile, persistent-cache reads
included), with jaxpr tracing and MLIR lowering beside, and, given pytest's ``--durations``
output, each file's whole time.
"""

from __future__ import annotations

import argparse
import json
import re
from collections import defaultdict
from pathlib import Path

KEYS = ("backend_compile_duration", "jaxpr_trace_duration", "jaxpr_to_mlir_module_duration")


def load(folder) -> dict:
    tests: dict = {}
    for f in sorted(Path(folder).glob("*.json")):
        for t, d in json.loads(f.read_text()).items():
            tests[t] = d
    return tests


def durations(log) -> dict:
    """``{file: seconds}`` from pytest's ``--durations=0`` lines (setup, call, teardown)."""
    out: dict = defaultdict(float)
    for line in Path(log).read_text().splitlines():
        m = re.match(r"^([0-9.]+)s (call|setup|teardown)\s+(\S+?)::", line)
        if m:
            out[m.group(3)] += float(m.group(1))
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder")
    p.add_argument("--durations", default=None)
    p.add_argument("--top", type=int, default=25)
    a = p.parse_args(argv)
    tests = load(a.folder)
    by_file: dict = defaultdict(lambda: defaultdict(float))
    for t, d in tests.items():
        f = t.split("::")[0]
        for k in (*KEYS, "programs"):
            by_file[f][k] += d.get(k, 0.0)
    wall = durations(a.durations) if a.durations else {}
    tot = {k: sum(v[k] for v in by_file.values()) for k in (*KEYS, "programs")}
    print(f"{len(tests)} tests; compile {tot[KEYS[0]]:.0f} s, tracing {tot[KEYS[1]]:.0f} s, "
          f"lowering {tot[KEYS[2]]:.0f} s over {tot['programs']:.0f} compiles (cache reads "
          f"included)" + (f"; the tests' own time {sum(wall.values()):.0f} s" if wall else ""))
    print(f"{'file':44} {'wall':>7} {'compile':>8} {'trace':>7} {'lower':>7} {'programs':>9}")
    rows = sorted(by_file.items(), key=lambda kv: -kv[1][KEYS[0]])
    for f, v in rows[:a.top]:
        print(f"{f:44} {wall.get(f, float('nan')):7.1f} {v[KEYS[0]]:8.1f} {v[KEYS[1]]:7.1f} "
              f"{v[KEYS[2]]:7.1f} {v['programs']:9.0f}")


if __name__ == "__main__":
    main()
