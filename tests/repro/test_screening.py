"""The screening's selection rule (docs/decisions.md, "The selection rule") on made-up rows,
and its rendering from the committed runs."""

import json
from pathlib import Path

from kagt_repro.screening import HEALTH_CACHE, choose, screening_markdown, screening_rows

REPO = Path(__file__).resolve().parents[2]


def _rows(tag, val, passes, r3=1.0, n=9):
    return [{"tag": tag, "val_nll": val, "passes": p, "r2": 1.0, "r3": r3, "test_ade": 9.9,
             "base_test_ade": 0.5} for p in ([passes] * n if isinstance(passes, bool)
                                              else passes)]


def test_eligible_candidate_with_lowest_val_nll_wins_and_test_numbers_do_not_count():
    rows = _rows("a", -2.0, True) + _rows("b", -2.1, True) + _rows("c", -3.0, False)
    d = choose(rows)
    assert d["choice"] == "b" and d["eligible"] == ["a", "b"]
    for r in rows:  # test numbers never enter the rule
        r["test_ade"] = 0.1 if r["tag"] == "a" else 5.0
    assert choose(rows)["choice"] == "b"


def test_near_tie_goes_to_the_lower_x3_ratio():
    rows = _rows("a", -2.000, True, r3=0.9) + _rows("b", -2.005, True, r3=1.1)
    assert choose(rows)["choice"] == "a"


def test_none_eligible_fewest_failures_then_val_nll():
    rows = (_rows("a", -2.5, [False] * 3 + [True] * 6) + _rows("b", -2.0, [False] + [True] * 8)
            + _rows("c", -1.0, [False] + [True] * 8))
    assert choose(rows)["choice"] == "b"


def test_no_choice_while_a_candidate_is_incomplete():
    d = choose(_rows("a", -2.0, True) + _rows("b", -2.5, True, n=4))
    assert d["choice"] is None and d["complete"] == ["a"]
    assert "No choice yet: b" in screening_markdown([], d)


def test_a_screened_option_is_reported_and_never_chosen_even_when_best_or_incomplete():
    rows = _rows("a", -2.0, True) + _rows("rbaug", -3.0, True)  # the option is better
    d = choose(rows)
    assert d["choice"] == "a" and d["options"] == ["rbaug"] and "rbaug" in d["summary"]
    md = screening_markdown([], d)
    assert "| rbaug (option) | 9 |" in md and "**a**" in md and "never chosen (rbaug)" in md
    # an option still training does not hold the candidates' choice back
    assert choose(_rows("a", -2.0, True) + _rows("rbaug", -3.0, True, n=2))["choice"] == "a"


def test_rows_from_the_committed_runs_pair_each_run_with_its_seeds_base():
    cache = json.loads(HEALTH_CACHE.read_text())  # older runs' stress, committed
    before = dict(cache)
    rows = screening_rows(REPO / "results" / "runs", ["ra"], cache, scenes=("eth",),
                          seeds=(0,))
    assert len(rows) == 1 and cache == before  # new runs carry their own stress and health
    r = rows[0]
    assert r["base_x2"] > 0 and abs(r["r2"] - r["x2"] / r["base_x2"]) < 1e-12
    assert r["gain"] < 100  # the reading's tcn_bn1 is healthy


def test_kagt_study_toml_is_the_config_of_the_committed_study_runs():
    from kagt_jax.config import load_config, load_json_config

    base = load_config(REPO / "configs" / "kagt_study.toml")
    for name in ("eth-st_graph-a0.3-s2", "zara2-st_graph-a0.3-s0"):
        run = load_json_config(REPO / "results" / "runs" / name / "config.json")
        assert base.replace(scene=run.scene, train={"seed": run.train.seed}) == run, name
    from kagt_repro.screening import run_name

    # and each screening config is its runs' config (rb's runs are the rb Tables' runs)
    for tag in ("ra", "rb"):
        cand = load_config(REPO / "configs" / "repro" / f"screen_{tag}.toml")
        run = load_json_config(REPO / "results" / "runs" / run_name("eth", 1, tag) /
                               "config.json")
        assert cand.replace(scene="eth", train={"seed": 1}) == run, tag


def test_study_health_fills_the_cache_for_runs_without_it_and_reuses_it(tmp_path):
    """bin/study.py --health: a committed run that predates the stress test gets its health
    and stress computed into <results>/../screening/health.json, the same numbers as the
    committed cache's; a second call only reads them."""
    import shutil
    import subprocess
    import sys

    runs = tmp_path / "results" / "runs"
    src = REPO / "results" / "runs" / "univ-base-a0-s0"
    shutil.copytree(src, runs / src.name, ignore=shutil.ignore_patterns("per_ped.npz"))
    cmd = [sys.executable, str(REPO / "bin" / "study.py"), "--health", "--results", str(runs)]
    first = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert first.returncode == 0, first.stderr
    assert "univ-base-a0-s0: computed" in first.stdout
    got = json.loads((tmp_path / "results" / "screening" / "health.json").read_text())
    want = json.loads(HEALTH_CACHE.read_text())["univ-base-a0-s0"]
    for s, v in want["stress"]["scales"].items():
        assert abs(got["univ-base-a0-s0"]["stress"]["scales"][s]["ade"] - v["ade"]) < 1e-5
    assert got["univ-base-a0-s0"]["health"]["layers"].keys() == want["health"]["layers"].keys()
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert again.returncode == 0 and "univ-base-a0-s0: cached" in again.stdout
