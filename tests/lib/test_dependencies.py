"""pyproject's dependency bounds are the ones tested (issue 50, defect 5): every lower bound
is the release that constraints-lowest.txt pins (the file .ci/lowest installs and runs the
numerics, checkpoint and stream tests with), and every bound lies within the versions the
golden numbers were recorded with (constraints.txt)."""

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

REPO = Path(__file__).resolve().parents[2]


def _pins(name: str) -> dict[str, Version]:
    out = {}
    for line in (REPO / name).read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            pkg, ver = line.split("==")
            out[pkg.strip().lower()] = Version(ver.strip())
    return out


def _requirements() -> dict[str, Requirement]:
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    return {Requirement(d).name.lower(): Requirement(d) for d in deps}


def test_every_lower_bound_is_the_pinned_lowest_release():
    lowest = _pins("constraints-lowest.txt")
    for name, req in _requirements().items():
        lows = [Version(s.version) for s in req.specifier if s.operator == ">="]
        assert lows, f"{name}: no lower bound"
        assert lows[0] == lowest[name], f"{name}: pyproject says >={lows[0]}, " \
                                        f"constraints-lowest.txt pins {lowest.get(name)}"


def test_the_recorded_and_the_lowest_versions_both_satisfy_pyproject():
    reqs = _requirements()
    for pins in (_pins("constraints.txt"), _pins("constraints-lowest.txt")):
        for name, req in reqs.items():
            assert req.specifier.contains(pins[name]), f"{name} {pins[name]} outside {req}"


def test_ci_runs_the_lowest_versions():
    ci = (REPO / ".ci" / "run").read_text()
    assert re.search(r"^bash \.ci/lowest", ci, re.M)
    assert "constraints-lowest.txt" in (REPO / ".ci" / "lowest").read_text()
