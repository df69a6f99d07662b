"""docs/RESULTS.md: the rendering of a small fixture of results, and the committed file."""

import json
from pathlib import Path

import pytest

from kagt_jax.config import SCENES
from kagt_repro.aggregate import load
from kagt_repro.report import claims, render

REPO = Path(__file__).resolve().parents[2]


def _run(root, scene, variant, alpha, seed, ade, fde):
    d = root / "runs" / f"{scene}-{variant}-a{alpha:g}-s{seed}"
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"scene": scene, "train": {"seed": seed}}))
    keys = {"ade": ade, "fde": fde, "joint_ade": ade + 0.1, "joint_fde": fde + 0.1,
            "mean_ade": ade + 0.2, "mean_fde": fde + 0.2, "var_ade": 0.5, "var_fde": 0.8,
            "nll": -1.5, "n_peds": 100}
    samplers = {"qmc": {k: v - 0.01 for k, v in keys.items() if k != "n_peds"},
                "coherent": {k: v - 0.05 for k, v in keys.items() if k != "n_peds"}}
    (d / "result.json").write_text(json.dumps({**keys, "samplers": samplers,
                                               "machine": "box", "jax": "0.x",
                                               "commit": "abc1234"}))
    (d / "metrics.jsonl").write_text("\n".join(json.dumps({"epoch": e, "val_loss": -e / 10})
                                               for e in range(3)) + "\n")


@pytest.fixture()
def fixture(tmp_path):
    root = tmp_path / "results"
    for seed, off in ((0, 0.0), (1, 0.1), (2, 0.2)):
        for sc in SCENES:
            _run(root, sc, "base", 0, seed, 0.5 + off, 1.0 + off)
            _run(root, sc, "st_graph", 0.3, seed, 0.45 + off, 0.9 + off)
    _run(root, "eth", "s_graph", 0.3, 0, 0.4, 0.8)  # one run of a table-4 row
    _run(root, "eth", "base", 0, 7, 9.0, 9.0)  # a seed outside the study: left out
    (root / "runs" / "hotel-base-a0-s0-diag").mkdir()  # a tagged folder: not a study run
    return root


def test_cells_are_mean_sd_over_seeds_and_the_claims_follow(fixture):
    data = load(fixture)
    md = render(data, figures=False)
    assert "| Base (ours) | 0.60±0.10 / 1.10±0.10 | 0.60±0.10 / 1.10±0.10" in md
    assert "| KAGT a=0.3, study reading (ours) | 0.55±0.10 / 1.00±0.10" in md
    assert "| S-Graph a=0.3, study reading (ours) | 0.40 [1] / 0.80 [1] | - |" in md
    assert "9.00" not in md  # seed 7 is not part of the study
    assert all(v.startswith("not measurable yet") for _, v in claims(data))  # no rb runs
    verdicts = dict(claims(data, reading=None))
    kagt = next(v for c, v in verdicts.items() if c.startswith("KAGT"))
    assert kagt.startswith("lower on average here") and "-8.3%" in kagt
    assert "Without ETH lower (AVG ADE 0.550 vs 0.600, -8.3%" in kagt
    assert all(v.startswith("not measurable yet") for c, v in verdicts.items()
               if not c.startswith("KAGT"))
    # Paired by seed: KAGT - Base = -0.05 ADE on every scene and seed.
    assert "| KAGT a=0.3, study reading - Base, ADE (m) | -0.050±0.000 |" in md
    assert ("| KAGT a=0.3, study reading - Base, FDE (m) | "
            + " | ".join(["-0.100±0.000"] * 7) + " |") in md
    # One eth run of S-Graph: its eth cell alone, no AVG of either kind.
    assert ("| S-Graph a=0.3, study reading - Base, ADE (m) | -0.100 [1] | - | - | - | - | - "
            "| - |") in md
    # The samplers table: AVG under mc, qmc and coherent.
    assert ("| Base (ours) | 0.60±0.10 / 1.10±0.10 | 0.59±0.10 / 1.09±0.10 | "
            "0.55±0.10 / 1.05±0.10 |") in md
    # Best validation NLL: every fixture run's lowest val_loss is -0.2; ties go to the first.
    assert "| Base (ours) | " + " | ".join(["-0.20±0.00"] * 6) + " |" in md
    assert "| S-Graph a=0.3, study reading (ours) | -0.20 [1] | - | - | - | - | - |" in md
    assert "validation would choose): ETH: Base (ours); HOTEL: Base (ours)" in md
    assert md == render(load(fixture), figures=False)  # the same results, the same bytes


def test_bin_report_writes_and_checks(fixture, tmp_path):
    from kagt_repro.commands import report as report_cli  # bin/report.py
    from kagt_repro.front import BEGIN, CLAIMS_BEGIN, CLAIMS_END, END

    out = tmp_path / "R.md"
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\n{BEGIN}\nold\n{END}\n\n{CLAIMS_BEGIN}\n{CLAIMS_END}\n"
                      "the rest\n")
    args = ["--results", str(fixture), "--out", str(out), "--no-figures", "--readme", str(readme),
            "--guide", str(tmp_path / "no-guide.md"), "--forecaster", str(tmp_path / "no.md")]
    assert report_cli.main(args) == 0
    assert "old" not in readme.read_text() and readme.read_text().endswith("the rest\n")
    assert report_cli.main([*args, "--check"]) == 0
    out.write_text(out.read_text() + "edited\n")
    assert report_cli.main([*args, "--check"]) == 1
    report_cli.main(args)
    readme.write_text(readme.read_text().replace("| Base", "| edited Base"))
    assert report_cli.main([*args, "--check"]) == 1  # the README's table is checked too


def test_committed_docs_are_the_render_of_the_committed_results():
    # docs/RESULTS.md, the README's results table and claims, the guide's claims block and
    # docs/forecaster.md: one render of results/ (bin/report.py --check)
    from kagt_repro.commands.report import rendered

    docs = rendered(REPO / "results", REPO / "docs" / "RESULTS.md", REPO / "README.md",
                    REPO / "docs" / "guide.md", REPO / "docs" / "forecaster.md")
    assert len(docs) == 4
    for f, text in docs.items():
        assert f.read_text() == text, f"{f.name} is stale: run python bin/report.py"
    claims = [x for x in docs[REPO / "README.md"].splitlines() if x.startswith("- **KAGT rb")]
    assert claims and all(c in docs[REPO / "docs" / "guide.md"] for c in claims)
    assert all(c in docs[REPO / "docs" / "RESULTS.md"] for c in claims)
    # the README's claims are read off the forecaster page's rows: the same as judging the
    # claims that need no evaluation on their own
    from kagt_repro import final

    alone = final.claim_sentences(final.claims(REPO / "results" / "runs", with_scv=False))
    assert alone and all(c in docs[REPO / "README.md"] for c in alone)


def test_the_default_reading_leads_every_table_as_its_runs_land(fixture):
    def tagged(scene, variant, alpha, seed, ade):
        _run(fixture / "new", scene, variant, alpha, seed, ade, 2 * ade)
        src = fixture / "new" / "runs" / f"{scene}-{variant}-a{alpha:g}-s{seed}"
        src.rename(fixture / "runs" / (src.name + "-rb_tables"))

    tagged("eth", "st_graph", 0.3, 0, 0.41)
    md = render(load(fixture), figures=False)
    assert "1 of the 45 runs of Tables 1 and 4 committed" in md
    assert "| KAGT a=0.1" not in md
    tagged("eth", "st_graph", 0.1, 0, 0.43)
    lines = render(load(fixture), figures=False).splitlines()
    t3 = lines[lines.index("## Table 3: alpha (and alpha = 0: attention without MMD)"):]
    t3 = t3[:t3.index("## Table 4: which attention graph")]
    rows = [x.split(" |")[0] for x in t3 if x.startswith("| ") and "ETH" not in x]
    # the paper row of each configuration once, before its first row of ours; the Base, the
    # default reading (plain labels), then the study reading
    assert rows == ["| paper: Base", "| Base (ours)", "| paper: KAGT a=0.1",
                    "| KAGT a=0.1 (ours)", "| paper: KAGT a=0.3", "| KAGT a=0.3 (ours)",
                    "| KAGT a=0.3, study reading (ours)"]
    line = next(x for x in t3 if x.startswith("| KAGT a=0.1 (ours)"))
    assert "0.43 [1] / 0.86 [1]" in line


def test_alphas_are_compared_on_validation_nll_over_the_seeds_they_share(fixture):
    from kagt_repro.chosen import val_nll_section

    def tagged(scene, alpha, seed, best):
        _run(fixture / "new", scene, "st_graph", alpha, seed, 0.4, 0.8)
        src = fixture / "new" / "runs" / f"{scene}-st_graph-a{alpha:g}-s{seed}"
        (src / "metrics.jsonl").write_text("".join(json.dumps({"epoch": e, "val_loss": v}) + "\n"
                                                   for e, v in enumerate((0.0, best, -1.0))))
        src.rename(fixture / "runs" / (src.name + "-rb_tables"))

    configs = ("st_graph-a0.3", "st_graph-a0.1", "st_graph-a0.5")
    for sc in SCENES:  # a=0.3: seeds 0 and 1; seed 1 is much better on validation
        tagged(sc, 0.3, 0, -2.0)
        tagged(sc, 0.3, 1, -3.0)
    for sc in SCENES[:4]:  # a=0.1: seed 0 on four scenes only
        tagged(sc, 0.1, 0, -2.5)
    lines = val_nll_section(load(fixture), configs)
    a3 = next(x for x in lines if x.startswith("| KAGT a=0.3, reading rb"))
    assert "| -2.500±0.707 [2] |" in a3  # the lowest val_loss of each run, mean±sd over seeds
    assert not any(x.startswith("| KAGT a=0.5") for x in lines)  # no run, no row
    assert lines[-1].startswith("Lowest AVG best validation NLL: not yet")
    tagged("zara2", 0.1, 0, -2.5)  # now seed 0 has all five scenes at both alphas
    lines = val_nll_section(load(fixture), configs)
    a1 = next(x for x in lines if x.startswith("| KAGT a=0.1, reading rb"))
    assert a1.endswith("| -2.500 [1] |")
    # compared over seed 0 only (a=0.1 has no seed 1), where a=0.1 is lower: not a=0.3's
    # two-seed mean (-2.5), which would tie
    assert lines[-1] == ("Lowest AVG best validation NLL over the seeds every alpha has with "
                         "all five scenes (0): KAGT a=0.1 (KAGT a=0.3 -2.000; KAGT a=0.1 "
                         "-2.500).")


def _stress(x2, x3, gain):
    return {"health": {"eps": 1e-5, "layers": {"tcn_bn1": {"min_var": 1e-3, "max_var": 1e-2,
                                                            "max_gain": gain}}, "warnings": []},
            "stress": {"split": "x/val", "samples": 20, "seed": 0,
                       "scales": {s: {"ade": a, "fde": 2 * a, "nll": 0.0, "cv_ade": a,
                                      "cv_fde": a} for s, a in
                                  (("1", 0.3), ("2", x2), ("3", x3))}}}


def test_stress_goal_is_judged_per_run_against_the_same_seeds_base(fixture):
    from kagt_repro.chosen import stress_section

    # Base runs predate the stress test: theirs come from results/screening/health.json
    cache = {f"{sc}-base-a0-s{s}": _stress(1.0, 2.0, 15.0) for sc in SCENES for s in (0, 1)}
    (fixture / "screening").mkdir()
    (fixture / "screening" / "health.json").write_text(json.dumps(cache))
    for sc in SCENES:
        for s in (0, 1):
            d = fixture / "runs" / f"{sc}-st_graph-a0.3-s{s}-rb_tables"
            src = fixture / "runs" / f"{sc}-st_graph-a0.3-s{s}"
            d.mkdir()
            for f in ("config.json", "metrics.jsonl"):
                (d / f).write_bytes((src / f).read_bytes())
            res = json.loads((src / "result.json").read_text())
            # hotel seed 1 is 1.2x the Base at 2x speed: over the 1.10 goal; eth seed 0 is
            # 1.3x at 3x: over 1.25; the others are at 1.05 / 1.2
            x2 = 1.2 if (sc, s) == ("hotel", 1) else 1.05
            x3 = 2.6 if (sc, s) == ("eth", 0) else 2.4
            # tcn_bn1's gain: 100 in the run missing at 2x, 40 in seed 1's others, 20 in seed 0's
            res.update(_stress(x2, x3, 100.0 if (sc, s) == ("hotel", 1) else 20.0 + 20.0 * s))
            (d / "result.json").write_text(json.dumps(res))
    lines = stress_section(load(fixture))
    kagt = next(x for x in lines if x.startswith("| KAGT a=0.3 rb / Base"))
    cells = [c.strip() for c in kagt.strip("|").split("|")]
    assert cells[1] == "1.05 / 1.30 [2]"  # eth: the worst seed's ratios, two seeds
    assert cells[2] == "1.20 / 1.20 [2]"  # hotel
    assert cells[3] == "1.05 / 1.20 [2]"
    # the gain over the runs that meet the goal / over the two that miss it (eth s0, hotel s1)
    assert cells[6] == "8 of 10" and cells[7] == "20-40 / 20-100"
    base = next(x for x in lines if x.startswith("| Base (ours)"))
    assert base.rstrip(" |").endswith("15-15")
    # without the Base's cached stress there is nothing to compare with
    (fixture / "screening" / "health.json").write_text("{}")
    kagt = next(x for x in stress_section(load(fixture)) if x.startswith("| KAGT a=0.3 rb"))
    assert kagt.count("| - ") >= 6
