"""The README's results table, rendered from the committed results like docs/RESULTS.md.

``readme_table(data, results_root)`` returns the markdown between the README's markers
``<!-- results:begin -->`` and ``<!-- results:end -->``; ``bin/report.py`` writes it there and
``bin/report.py --check`` fails when the README holds anything else, so the front page's
numbers cannot drift from ``results/``. Its first table is the main job's own output
(``results/main_job/eval.json``, written by the main job with ``--json``), so what a reader
sees is what the command prints; the second gives the seeds' means of the runs trained here.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import chosen_key
from kagt_repro.cells import head, ours, pair, paper_pair, row
from kagt_repro.paper import TABLE1

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"

MAIN_JOB = Path("main_job") / "eval.json"  # under results/: the main job's own --json output
# The README's main job (its "Two commands"); results/main_job/eval.json is its output with
# ``--json`` (``python bin/eval.py MAIN_JOB_ARGS --json results/main_job/eval.json``).
MAIN_JOB_ARGS = ("--weights social-stgcnn,kagt_plus,kagt,kagt_study,base --baselines "
                 "linear,cv,scv --samples 20 --scene all")
SERVED_LABELS = {"social-stgcnn": "`social-stgcnn` (released weights)",
                 "kagt_plus": "`kagt_plus`", "kagt": "`kagt`", "kagt_study": "`kagt_study`",
                 "base": "`base`", "linear": "linear (baseline)",
                 "cv": "constant velocity (baseline)",
                 "scv": "sampled constant velocity (baseline, spreads chosen on val)"}
SET_SEEDS = (0, 1, 2, 3, 4)  # the learned set's committed seeds (kagt_repro.final)


def main_job(results_root) -> dict | None:
    """The committed output of the main job (``MAIN_JOB``), or None before it exists."""
    f = Path(results_root) / MAIN_JOB
    return json.loads(f.read_text()) if f.is_file() else None


def served_rows(job: dict) -> list[str]:
    """One row per model of the main job: what it prints (2 decimals), AVG last."""
    lines = []
    for name, m in job["models"].items():
        cells = [f"{m['scenes'][s]['ade']:.2f} / {m['scenes'][s]['fde']:.2f}" for s in SCENES]
        cells.append(f"{m['avg']['ade']:.2f} / {m['avg']['fde']:.2f}")
        lines.append(row(SERVED_LABELS.get(name, f"`{name}`"), cells))
    return lines


def _set_row(results_root: Path):
    """KAGT rb + its learned sample set (``sample_set.json`` test numbers), mean ± sd over the
    seeds that have a set on every scene; None until one seed has all five."""
    per = {s: {} for s in SCENES}
    for sc in SCENES:
        for sd in SET_SEEDS:
            f = results_root / "runs" / f"{sc}-st_graph-a0.3-s{sd}-rb_tables" / "sample_set.json"
            if f.is_file():
                t = json.loads(f.read_text())["test"]
                per[sc][sd] = (t["ade"], t["fde"])
    full = [sd for sd in SET_SEEDS if all(sd in per[sc] for sc in SCENES)]
    if not full:
        return None
    cells = [pair([per[sc][sd][0] for sd in full], [per[sc][sd][1] for sd in full])
             for sc in SCENES]
    avg = [[float(np.mean([per[sc][sd][i] for sc in SCENES])) for sd in full] for i in (0, 1)]
    cells.append(pair(*avg))
    seeds = f"seeds {full[0]}-{full[-1]}" if full == list(range(full[0], full[-1] + 1)) \
        else "seeds " + ", ".join(map(str, full))
    return row(f"KAGT rb + learned sample set (kagt_plus's runs, {seeds})", cells)


def readme_table(data, results_root) -> str:
    """The README's results block (see the module docstring): what the main job prints,
    then the seeds' means of the models trained here, then the paper's rows."""
    lines = [BEGIN, ""]
    job = main_job(results_root)
    if job is not None:
        p = job.get("provenance", {})
        lines += ["What the main job prints (`python bin/eval.py " + MAIN_JOB_ARGS + "`): each "
                  "named model serves one run per scene, the seed chosen on validation:", "",
                  *head(None), *served_rows(job), "",
                  f"Its output is committed as `results/{MAIN_JOB.as_posix()}` (commit "
                  f"{p.get('commit', '?')}, jax {p.get('jax', '?')}, CPU); "
                  "`tests/lib/test_readme.py` reruns it on HOTEL and compares.", ""]
    lines += ["The runs trained here, mean ± sd over seeds (each seed a run per scene), and "
              "the paper's rows:", "", *head(None)]
    lines.append(row("Base, trained here (seeds 0-2)", ours(data, "base", "ade", "fde",
                                                           last="")))
    key = chosen_key("st_graph-a0.3")
    if data["runs"].get(key):
        lines.append(row("KAGT, reading rb (seeds 0-2)", ours(data, key, "ade", "fde",
                                                             last="")))
    s = _set_row(Path(results_root))
    if s:
        lines.append(s)
    for name, label in (("S-STGCNN (Base)", "paper: Social-STGCNN"),
                        ("KAGT (Proposed)", "paper: KAGT")):
        pp = TABLE1[name]
        lines.append(row(label, [paper_pair(pp[s]) for s in SCENES] + [paper_pair(pp["avg"])]))
    lines += ["", "ADE / FDE in metres, per-agent best of 20 samples, leave one scene out "
              "(`python bin/report.py` writes both tables from `results/`; docs/RESULTS.md "
              "has the rest).", "", END]
    return "\n".join(lines)


CLAIMS_BEGIN, CLAIMS_END = "<!-- claims:begin -->", "<!-- claims:end -->"


def claims_block(results_root, rows: list[dict] | None = None) -> str:
    """The five-seed claims (``kagt_repro.final.claims`` without those against sampled CV
    and the CV fan), between ``CLAIMS_BEGIN`` and ``CLAIMS_END``: the same lines in the README,
    docs/RESULTS.md and docs/guide.md."""
    from kagt_repro import final  # the forecaster's comparison (it imports the evaluation)

    if rows is None:
        rows = final.claims(Path(results_root) / "runs", with_scv=False)
    return "\n".join([CLAIMS_BEGIN, "", *final.claim_sentences(rows), "",
                      "Paired bootstrap over seeds and test pedestrians, AVG over the five "
                      "scenes (negative: the first is better); `python bin/report.py` writes "
                      "these lines from `results/runs/*/per_ped.npz`.", "", CLAIMS_END])


def results_lead(results_root, rows: list[dict] | None = None) -> list[str]:
    """docs/RESULTS.md's first section: the five-seed claims (``claims_block``'s lines) and
    every metric of the models with five seeds (``kagt_repro.final.metric_rows``)."""
    from kagt_repro import final

    runs = Path(results_root) / "runs"
    if rows is None:
        rows = final.claims(runs, with_scv=False)
    return ["## At five seeds: the claims and the models", "",
            "The seeds 0-4 of the forecaster's runs (docs/forecaster.md), where the tables "
            "below use the study's seeds 0-2; the README shows the same claims.", "",
            *final.claim_sentences(rows), "",
            "Every metric, AVG over the five test scenes, mean ± sd over the seeds (best of 20 "
            "per agent unless a column says otherwise):", "",
            *final.metric_rows(final.collect(runs)), ""]


def forecaster_doc(results_root, rows: list[dict] | None = None) -> str:
    """docs/forecaster.md: the screening, the claims, pairing, the final comparison and the
    field's table (``bin/forecast.py --report`` writes it). ``rows``: ``final.claims(runs)``
    where the caller has it."""
    from kagt_repro import final, pairing, per_ped, standing
    from kagt_repro import forecaster as fc

    runs = Path(results_root) / "runs"
    if rows is None:
        rows = final.claims(runs)
    return fc.render(fc.screen(runs), per_ped.claims(runs),
                     [*pairing.section(runs), *final.section(runs, rows),
                      *standing.section(runs)])


def replace_block(readme: str, block: str, begin: str = BEGIN, end: str = END,
                  name: str = "README.md") -> str:
    """``readme`` with its block between ``begin`` and ``end`` replaced by ``block`` (a
    ``ValueError`` naming ``name`` when the markers are missing)."""
    pat = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if not pat.search(readme):
        raise ValueError(f"{name} has no {begin} ... {end} block")
    return pat.sub(lambda _m: block, readme, count=1)
