"""docs/benchmarks.md is the render of the committed benchmark files (bench/summary.py)."""

import importlib.util
import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _summary():
    spec = importlib.util.spec_from_file_location("bench_summary", REPO / "bench" / "summary.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_committed_benchmarks_md_is_the_render_of_bench_results():
    s = _summary()
    assert (REPO / "docs" / "benchmarks.md").read_text() == s.render(s.load()), \
        "docs/benchmarks.md is stale: run python bench/summary.py"


def test_a_figure_follows_its_file(tmp_path):
    s = _summary()
    src = json.loads((REPO / "bench" / "results" / "eval_speed.json").read_text())
    (tmp_path / "eval_speed.json").write_text(json.dumps({**src, "warm_s": 4.25, "cpu": "X"}))
    md = s.render(s.load(tmp_path))
    row = next(x for x in md.splitlines() if "whole process" in x)
    assert f"{src['cold_s']:.1f} / 4.2 s" in row and row.endswith("| X, " + src["machine"] + " |")
    assert "sweep" not in md  # no train_speed.json there: no row from it
