"""The end-to-end fault probe (``kagt-fault-probe``), CI subset: real CLI processes on bad
input, damaged run folders, a held lock and an interrupted run. The full probe (47 cases,
``python scripts/fault_probe.py``) writes docs/fault_probe.md; the in-process checks of the
same classes are in tests/lib/test_faults.py. Deselect with ``-m "not fault_probe"``."""

import pytest

from kagt_repro.commands.fault_probe import cases, run_cases, table, verdict


@pytest.mark.fault_probe
def test_fault_probe_ci_subset(tmp_path):
    rows = run_cases(ci=True)
    names = [r[0] for r in rows]
    assert len(names) == len({c.name for c in cases(tmp_path) if c.ci}) + 1  # + the lock
    bad = [r for r in rows if r[3] != "ok"]
    assert not bad, table(rows)


def test_fault_probe_verdicts():
    assert verdict(2, "error: x", 2, "error") == "ok"
    assert verdict(0, "fine", 2, "error") == "SILENT"
    assert verdict(1, "Traceback (most recent call last):\n", 1, "") == "TRACEBACK"
    assert verdict(2, "error: other", 2, "expected") == "UNCLEAR"
