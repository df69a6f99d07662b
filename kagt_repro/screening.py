"""The screening of KAGT readings (issue 18): candidates, their runs, the selection rule.

A candidate is a config (``configs/repro/screen_<tag>.toml``) trained as ST-Graph, alpha 0.3, on
eth, hotel and zara1 with seeds 0, 1, 2; its runs are committed as
``results/runs/<scene>-st_graph-a0.3-s<seed>-<tag>``. The committed study's own runs (no tag)
are the candidate ``study``. The rule (docs/decisions.md, "KAGT readings: the selection
rule", written before the screening runs) uses validation data only: best validation NLL,
the val stress test against the same seed's Base, and model health as a report.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT
from kagt_jax.evaluation.health import run_health
from kagt_jax.names import RunName
from kagt_jax.training.queue import RunSpec
from kagt_jax.training.rundir import load_run_variables
from kagt_repro.aggregate import known_stress
from kagt_repro.paper import STRESS_GOAL
from kagt_repro.readings import tables_tag

SCREEN_SCENES = ("eth", "hotel", "zara1")
SCREEN_SEEDS = (0, 1, 2)
# tag -> config; "study" is the committed reading (its runs exist, untagged).
CANDIDATES = {
    "ra": "configs/repro/screen_ra.toml",
    "rb": "configs/repro/screen_rb.toml",
}
# Screened the same way and reported beside the candidates, but never chosen: options beyond
# the paper (the issue keeps them out of the default reading).
OPTIONS = {
    "rbaug": "configs/repro/screen_rbaug.toml",  # rb + training-time speed augmentation x[1/2, 2]
    "rbrf": "configs/repro/screen_rbrf.toml",  # rb + random rotation and mirror flips (issue 32)
}
SCREENED = {**CANDIDATES, **OPTIONS}
# A candidate whose runs live under another tag: rb's nine screening runs are the same
# training as the rb Tables' runs of eth, hotel and zara1 at seeds 0-2 (byte-identical
# best.npz, checked when the copies were merged), so one copy is kept, ``-rb_tables``.
FOLDER_TAG = {"rb": tables_tag("rb")}


def folder_tag(tag: str) -> str:
    """The run-folder suffix of screening candidate or option ``tag``."""
    return FOLDER_TAG.get(tag, tag)


# The stress gate (the goal): at x2 and x3 speed, a run's val ADE at most this
# factor of the same scene's and seed's Base run.
GATE = STRESS_GOAL


def screen_specs(tags=tuple(CANDIDATES), scenes=SCREEN_SCENES, seeds=SCREEN_SEEDS):
    """The candidates' (or options') runs, eth first (where the committed reading breaks),
    seeds inner, candidates innermost: a partial screening still compares the candidates on
    one scene."""
    return [RunSpec(str(REPO_ROOT / SCREENED[t]), scene=sc, seed=sd, tag=folder_tag(t))
            for sc in scenes for sd in seeds for t in tags]


def run_name(scene: str, seed: int, tag: str | None) -> str:
    return str(RunName(scene, "st_graph", 0.3, seed, None if tag == "study" else folder_tag(tag)))


def base_name(scene: str, seed: int) -> str:
    return str(RunName(scene, "base", 0.0, seed))


def _read(folder: Path):
    """``(result.json, best.json)`` of a committed run."""
    return (json.loads((folder / "result.json").read_text()),
            json.loads((folder / "best.json").read_text()))


def run_stress(folder, res: dict, cache: dict, samples: int = 20, seed: int = 0) -> dict:
    """A committed run's ``{"health", "stress"}``: from its ``result.json`` (``res``) when it
    has them (runs exported since issue 18), else from ``cache``
    (``results/screening/health.json``), else computed from its ``best.npz`` and added to
    ``cache``."""
    folder = Path(folder)
    known = known_stress(folder.name, res, cache)
    if known is None:
        cfg, variables = load_run_variables(folder)
        known = cache[folder.name] = run_health(cfg, variables, samples=samples, seed=seed,
                                                streams=res.get("streams", 1))
    return known


def screening_rows(results_root, tags, cache: dict, scenes=SCREEN_SCENES,
                   seeds=SCREEN_SEEDS) -> list[dict]:
    """One row per candidate run that exists: val NLL, stress ratios to the Base, the gate,
    ``tcn_bn1``'s gain, and the test numbers (reported, never used)."""
    root = Path(results_root)
    rows = []
    for tag in tags:
        for sc in scenes:
            for sd in seeds:
                f = root / run_name(sc, sd, tag)
                b = root / base_name(sc, sd)
                if not (f / "result.json").is_file() or not (b / "result.json").is_file():
                    continue
                res, best = _read(f)
                res_b, _ = _read(b)
                h = run_stress(f, res, cache)
                hb = run_stress(b, res_b, cache)
                st, sb = h["stress"]["scales"], hb["stress"]["scales"]
                ratio = {s: st[s]["ade"] / sb[s]["ade"] for s in GATE}
                rows.append({
                    "tag": tag, "scene": sc, "seed": sd, "val_nll": best["val_loss"],
                    "x2": st["2"]["ade"], "x3": st["3"]["ade"], "base_x2": sb["2"]["ade"],
                    "base_x3": sb["3"]["ade"], "r2": ratio["2"], "r3": ratio["3"],
                    "passes": all(ratio[s] <= GATE[s] for s in GATE),
                    "gain": h["health"]["layers"].get("tcn_bn1", {}).get("max_gain"),
                    "base_gain": hb["health"]["layers"]["tcn_bn1"]["max_gain"],
                    "test_ade": res["ade"], "test_fde": res["fde"],
                    "base_test_ade": res_b["ade"],
                })
    return rows


def choose(rows: list[dict], n_runs: int = len(SCREEN_SCENES) * len(SCREEN_SEEDS),
           options=tuple(OPTIONS)) -> dict:
    """The selection rule (docs/decisions.md) over complete candidates: ``{"summary":
    {tag: {...}}, "choice": tag | None, "complete": [tags]}``. Rows of ``options`` (screened
    options, ``OPTIONS``) are summarised but take no part in the choice."""
    summary = _summary(rows)
    decision = _choose({t: s for t, s in summary.items() if t not in options}, n_runs)
    return {**decision, "summary": summary, "options": [t for t in summary if t in options]}


def _summary(rows: list[dict]) -> dict:
    summary = {}
    for tag in dict.fromkeys(r["tag"] for r in rows):
        rs = [r for r in rows if r["tag"] == tag]
        summary[tag] = {"runs": len(rs), "failures": sum(not r["passes"] for r in rs),
                        "val_nll": float(np.mean([r["val_nll"] for r in rs])),
                        "r2": float(np.mean([r["r2"] for r in rs])),
                        "r3": float(np.mean([r["r3"] for r in rs])),
                        "test_ade": float(np.mean([r["test_ade"] for r in rs])),
                        "base_test_ade": float(np.mean([r["base_test_ade"] for r in rs]))}
    return summary


def _choose(summary: dict, n_runs: int) -> dict:
    complete = [t for t, s in summary.items() if s["runs"] == n_runs]
    if len(complete) < len(summary):  # the rule compares the candidates on all their runs
        return {"summary": summary, "choice": None, "complete": complete}
    eligible = [t for t in complete if summary[t]["failures"] == 0]
    if eligible:
        ranked = sorted(eligible, key=lambda t: summary[t]["val_nll"])
        if len(ranked) > 1 and \
                summary[ranked[1]]["val_nll"] - summary[ranked[0]]["val_nll"] < 0.01:
            ranked[:2] = sorted(ranked[:2], key=lambda t: summary[t]["r3"])
    else:
        ranked = sorted(complete, key=lambda t: (summary[t]["failures"], summary[t]["val_nll"]))
    return {"summary": summary, "choice": ranked[0], "complete": complete,
            "eligible": eligible}


def _num(x: float) -> str:
    """3 decimals, or 3 significant digits in e-notation for a blown-up value."""
    return f"{x:.3f}" if abs(x) < 1000 else f"{x:.2e}"


def _ratio(x: float) -> str:
    return f"{x:.2f}" if abs(x) < 1000 else f"{x:.1e}"


def screening_markdown(rows: list[dict], decision: dict) -> str:
    """docs/screening.md: the runs, the summary per candidate and the choice."""
    out = ["# Screening of the KAGT readings (issue 18)", "",
           "Rendered by `python bin/screen.py --report` from the committed `results/runs/` "
           "(stress and health of runs exported before issue 18 are cached in "
           "`results/screening/health.json`). Rule: docs/decisions.md, \"The selection "
           "rule\". Validation numbers choose; test numbers are shown and never used.", "",
           "Stress: per-agent best-of-20 ADE (m) on the run's val split with every walker 2x "
           "/ 3x faster; ratio to the same scene's and seed's Base run; gate x2 <= "
           f"{GATE['2']:.2f}, x3 <= {GATE['3']:.2f}.", "",
           "| candidate | scene | seed | best val NLL | x2 ADE (Base) | x3 ADE (Base) | "
           "x2 / x3 ratio | gate | tcn_bn1 gain (Base) | test ADE/FDE | Base test ADE |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        gain = "-" if r["gain"] is None else f"{r['gain']:.0f}"
        out.append(f"| {r['tag']} | {r['scene']} | {r['seed']} | {r['val_nll']:.3f} | "
                   f"{_num(r['x2'])} ({r['base_x2']:.3f}) | {_num(r['x3'])} "
                   f"({r['base_x3']:.3f}) | {_ratio(r['r2'])} / {_ratio(r['r3'])} | "
                   f"{'pass' if r['passes'] else 'FAIL'} | "
                   f"{gain} ({r['base_gain']:.0f}) | {r['test_ade']:.3f}/{r['test_fde']:.3f} | "
                   f"{r['base_test_ade']:.3f} |")
    out += ["", "| candidate | runs | gate failures | mean best val NLL | mean x2 ratio | "
            "mean x3 ratio | mean test ADE (Base) |", "|---|---|---|---|---|---|---|"]
    options = decision.get("options", [])
    for t, s in decision["summary"].items():
        name = f"{t} (option)" if t in options else t
        out.append(f"| {name} | {s['runs']} | {s['failures']} | {s['val_nll']:.3f} | "
                   f"{_ratio(s['r2'])} | {_ratio(s['r3'])} | {s['test_ade']:.3f} "
                   f"({s['base_test_ade']:.3f}) |")
    out.append("")
    judged = [t for t in decision["summary"] if t not in options]
    if decision["choice"] is None:
        missing = [t for t in judged if t not in decision["complete"]]
        out.append(f"No choice yet: {', '.join(missing)} not complete (the rule compares the "
                   "candidates on all their runs).")
    else:
        missing = [t for t in judged if t not in decision["complete"]]
        out.append(f"Choice among the complete candidates ({', '.join(decision['complete'])})"
                   f": **{decision['choice']}**" +
                   (f"; incomplete, not judged: {', '.join(missing)}." if missing else "."))
    if options:
        out += ["", f"Screened options, beyond the paper and never chosen ({', '.join(options)}"
                "): reported beside the candidates. Their Base trains without the option, so "
                "their ratios say what the option buys a user (docs/decisions.md, \"Speed "
                "augmentation, screened as an option\")."]
    return "\n".join(out) + "\n"


HEALTH_CACHE = REPO_ROOT / "results" / "screening" / "health.json"
SCREENING_MD = REPO_ROOT / "docs" / "screening.md"


def render_report(tags, results_root, cache_file=HEALTH_CACHE, out=SCREENING_MD) -> str:
    """Render ``docs/screening.md`` from the committed runs (computing and caching the stress
    test of runs exported before it existed); returns the markdown."""
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    n = len(cache)
    rows = screening_rows(results_root, tags, cache)
    if len(cache) != n:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        cache_file.write_text(json.dumps(cache, indent=1, sort_keys=True) + "\n")
    md = screening_markdown(rows, choose(rows))
    out.write_text(md)
    return md
