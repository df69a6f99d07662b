"""The README's results table, rendered from the committed results like docs/RESULTS.md.

``readme_table(data, results_root)`` returns the markdown between the README's markers
``<!-- results:begin -->`` and ``<!-- results:end -->``; ``bin/report.py`` writes it there and
``bin/report.py --check`` fails when the README holds anything else, so the front page's
numbers cannot drift from ``results/``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import chosen_key
from kagt_repro.cells import head, ours, paper_pair, row
from kagt_repro.paper import TABLE1

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
SEEDS = (0, 1, 2)


def _baseline(data, model: str, label: str):
    ev = data["baselines"].get("mc")
    m = ev and ev["models"].get(model)
    if not m:
        return None
    cells = [f"{m['scenes'][s]['ade']:.2f} / {m['scenes'][s]['fde']:.2f}" for s in SCENES]
    return row(label, cells + [f"{m['avg']['ade']:.2f} / {m['avg']['fde']:.2f}"])


def _set_row(results_root: Path):
    """KAGT rb + its learned sample set (``sample_set.json`` test numbers), mean over the
    seeds that have a set on every scene; None until one seed has all five."""
    per = {s: {} for s in SCENES}
    for sc in SCENES:
        for sd in SEEDS:
            f = results_root / "runs" / f"{sc}-st_graph-a0.3-s{sd}-rb_tables" / "sample_set.json"
            if f.is_file():
                t = json.loads(f.read_text())["test"]
                per[sc][sd] = (t["ade"], t["fde"])
    full = [sd for sd in SEEDS if all(sd in per[sc] for sc in SCENES)]
    if not full:
        return None
    cells = []
    for sc in SCENES:
        v = np.array([per[sc][sd] for sd in full])
        cells.append(f"{v[:, 0].mean():.2f} / {v[:, 1].mean():.2f}")
    avg = np.array([[np.mean([per[sc][sd][i] for sc in SCENES]) for i in (0, 1)]
                    for sd in full])
    cells.append(f"{avg[:, 0].mean():.2f} / {avg[:, 1].mean():.2f}")
    return row(f"KAGT rb + learned sample set (ours, {len(full)} seeds)", cells)


def readme_table(data, results_root) -> str:
    """The README's results block (see the module docstring)."""
    lines = [BEGIN, "", *head(None)]
    for name, label in (("S-STGCNN (Base)", "paper: Social-STGCNN"),
                        ("KAGT (Proposed)", "paper: KAGT")):
        p = TABLE1[name]
        lines.append(row(label, [paper_pair(p[s]) for s in SCENES] + [paper_pair(p["avg"])]))
    for model, label in (("social-stgcnn", "released Social-STGCNN weights"),
                         ("cv", "constant velocity"),
                         ("scv", "sampled constant velocity (spreads chosen on val)")):
        r = _baseline(data, model, label)
        if r:
            lines.append(r)
    lines.append(row("Base, trained here (3 seeds)", ours(data, "base", "ade", "fde", last="")))
    key = chosen_key("st_graph-a0.3")
    if data["runs"].get(key):
        lines.append(row("KAGT, reading rb (ours, 3 seeds)", ours(data, key, "ade", "fde",
                                                                 last="")))
    s = _set_row(Path(results_root))
    if s:
        lines.append(s)
    lines += ["", "ADE / FDE in metres, per-agent best of 20 samples, leave one scene out; ours "
              "are mean ± sd over seeds 0-2 (`python bin/report.py` writes this table from "
              "`results/`; docs/RESULTS.md has the rest).", "", END]
    return "\n".join(lines)


def replace_block(readme: str, block: str) -> str:
    """``readme`` with its results block replaced by ``block`` (a ``ValueError`` when the
    markers are missing)."""
    pat = re.compile(re.escape(BEGIN) + r".*?" + re.escape(END), re.S)
    if not pat.search(readme):
        raise ValueError(f"README.md has no {BEGIN} ... {END} block")
    return pat.sub(lambda _m: block, readme, count=1)
