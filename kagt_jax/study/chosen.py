"""docs/RESULTS.md's section on the chosen KAGT reading (issue 18): Tables 1 and 4 again,
beside the committed study's reading, from the ``*-<reading>_tables`` runs committed so far."""

from __future__ import annotations

from kagt_jax.config import SCENES
from kagt_jax.study.aggregate import FULL_SEEDS, chosen_key, paired, per_seed
from kagt_jax.study.cells import head, ms, ours, paper_pair, row
from kagt_jax.study.paper import CHOSEN, CHOSEN_CONFIGS, CHOSEN_TAG, LABELS, TABLE4, TABLES

TOTAL = len(CHOSEN_CONFIGS) * len(SCENES) * FULL_SEEDS


def section(data) -> list[str]:
    """The markdown lines (empty when no run of the chosen reading is committed)."""
    n = sum(len(v) for c in CHOSEN_CONFIGS for v in data["runs"].get(chosen_key(c), {}).values())
    if not n:
        return []
    out = [f"## The chosen KAGT reading ({CHOSEN}): Tables 1 and 4 again (issue 18)", "",
           f"{n} of the {TOTAL} runs committed (`results/runs/*-{CHOSEN_TAG}`, `python "
           "bin/study.py --chosen`); a cell with `[n]` has n seeds, AVG only over seeds with "
           "all five scenes. The reading was chosen on validation (docs/screening.md); the "
           "Base runs are the study's.", "", *head(None)]
    out.append(row("paper: KAGT", [paper_pair(TABLE4["st_graph-a0.3"][k])
                                   for k in (*SCENES, "avg")]))
    out.append(row(LABELS["base"], ours(data, "base", "ade", "fde", last="")))
    for cfg in CHOSEN_CONFIGS:
        out.append(row(f"{LABELS[cfg]}, study reading", ours(data, cfg, "ade", "fde", last="")))
        out.append(row(f"{LABELS[cfg].replace(' (ours)', '')}, reading {CHOSEN} (ours)",
                       ours(data, chosen_key(cfg), "ade", "fde", last="")))
    t3 = [c for c in TABLES[3] if data["runs"].get(chosen_key(c))]
    if t3:  # Table 3 in the chosen reading (bin/study.py --chosen --tables 3), as it lands
        n3 = sum(len(v) for c in t3 for v in data["runs"][chosen_key(c)].values())
        out += ["", f"Table 3 in reading {CHOSEN}: {n3} of the "
                f"{len(TABLES[3]) * len(SCENES) * FULL_SEEDS} runs committed.", "",
                *head(None)]
        for c in ("st_graph-a0.3", *TABLES[3]):
            out.append(row(f"{LABELS[c]}, study reading", ours(data, c, "ade", "fde", last="")))
            if data["runs"].get(chosen_key(c)):
                out.append(row(f"{LABELS[c].replace(' (ours)', '')}, reading {CHOSEN} (ours)",
                               ours(data, chosen_key(c), "ade", "fde", last="")))
    out += ["", f"Reading {CHOSEN} minus the Base, paired by seed (ADE, m; negative: better); "
            "the largest ratio to the same seed's Base over scenes and seeds (the goal: at "
            "most 1.3):", ""]
    h = head("AVG without ETH")
    out += [h[0] + " max ratio |", h[1] + "---|"]
    for cfg in CHOSEN_CONFIGS:
        key = chosen_key(cfg)
        d = paired(data, key, "base", "ade")
        pa, pb = per_seed(data, key, "ade"), per_seed(data, "base", "ade")
        ratios = [pa[sc][s] / pb[sc][s] for sc in SCENES for s in pa[sc] if s in pb[sc]]
        out.append(row(f"{LABELS[cfg].replace(' (ours)', '')} {CHOSEN} - Base",
                       [ms(d[k], 3) for k in (*SCENES, "avg", "avg_no_eth")]
                       + [f"{max(ratios):.2f}" if ratios else "-"]))
    return out + [""]
