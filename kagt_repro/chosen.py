"""docs/RESULTS.md's section on the chosen KAGT reading (issue 18): Tables 1 and 4 again,
beside the committed study's reading, from the ``*-<reading>_tables`` runs committed so far."""

from __future__ import annotations

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import (
    FULL_SEEDS,
    best_val,
    chosen_key,
    paired,
    per_seed,
    stress_health,
)
from kagt_repro.cells import head, ms, row
from kagt_repro.paper import (
    CHOSEN,
    CHOSEN_CONFIGS,
    CHOSEN_TAG,
    LABELS,
    STRESS_GOAL,
    TABLES,
)

TOTAL = len(CHOSEN_CONFIGS) * len(SCENES) * FULL_SEEDS


def section(data) -> list[str]:
    """The markdown lines (empty when no run of the chosen reading is committed)."""
    n = sum(len(v) for c in CHOSEN_CONFIGS for v in data["runs"].get(chosen_key(c), {}).values())
    if not n:
        return []
    out = [f"## The default reading ({CHOSEN}) against the Base (issue 18)", "",
           f"{n} of the {TOTAL} runs of Tables 1 and 4 committed (`results/runs/*-{CHOSEN_TAG}`, "
           "`python bin/study.py --chosen`); the reading was chosen on validation "
           "(docs/screening.md); the Base runs are the study's. The tables below show it "
           "beside the study reading.", ""]
    t3 = [c for c in TABLES[3] if data["runs"].get(chosen_key(c))]
    if t3:
        out += val_nll_section(data, ("st_graph-a0.3", *TABLES[3]))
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
        out.append(row(f"{_short(cfg)} {CHOSEN} - Base",
                       [ms(d[k], 3) for k in (*SCENES, "avg", "avg_no_eth")]
                       + [f"{max(ratios):.2f}" if ratios else "-"]))
    return out + ["", *stress_section(data)]


def val_nll_section(data, configs) -> list[str]:
    """The alphas as model selection sees them: each configuration's best validation NLL in
    the chosen reading, mean±sd over seeds per scene and AVG (NLL alone, deterministic, so
    comparable across alphas; lower is better), and the alpha with the lowest AVG."""
    out = [f"Best validation NLL per alpha, reading {CHOSEN} (mean±sd over seeds; what model "
           "selection sees, no test split; lower is better):", "", *head(None)]
    avg = {}
    for c in configs:
        if not data["runs"].get(key := chosen_key(c)):
            continue
        v = best_val(data, key)
        out.append(row(f"{_short(c)}, reading {CHOSEN}",
                       [ms(v[sc].values(), 3) for sc in (*SCENES, "avg")]))
        avg[_short(c)] = v["avg"]  # {seed: AVG}, full seeds only
    common = sorted(set.intersection(*(set(a) for a in avg.values()))) if avg else []
    if len(avg) > 1 and common:
        mean = {k: float(np.mean([a[s] for s in common])) for k, a in avg.items()}
        out += ["", f"Lowest AVG best validation NLL over the seeds every alpha has with all "
                f"five scenes ({', '.join(map(str, common))}): {min(mean, key=mean.get)} "
                f"({'; '.join(f'{k} {m:.3f}' for k, m in mean.items())})."]
    else:
        out += ["", "Lowest AVG best validation NLL: not yet (no seed has all five scenes at "
                "every alpha)."]
    return out


def _short(config: str) -> str:
    """A configuration's label without " (ours)" (the rows here are all ours)."""
    return LABELS[config].replace(" (ours)", "")


def _gain(h: dict) -> float | None:
    return h["health"]["layers"].get("tcn_bn1", {}).get("max_gain") if h else None


def stress_section(data) -> list[str]:
    """The val stress goal and the health of the layer after the spatial attention: per scene
    the largest x2 / x3 ratio over seeds to the same seed's Base, and how many runs meet
    ``STRESS_GOAL``; ``tcn_bn1``'s largest test-time gain, lowest to highest over the runs that
    meet the goal and over those that miss it (whether a high gain is what makes a run miss)."""
    base = data["runs"].get("base", {})
    out = [f"Val stress test, reading {CHOSEN}: per scene the largest ratio over seeds of the "
           "best-of-20 val ADE with every walker 2x / 3x faster to the same seed's Base "
           f"(the goal: at most {STRESS_GOAL['2']:.2f} / {STRESS_GOAL['3']:.2f}); the runs "
           "that meet it; `tcn_bn1`'s test-time gain `1/sqrt(var + eps)` (the layer after the "
           "spatial attention; lowest-highest over the runs that meet the goal / that miss "
           "it). A Base run's stress and health "
           "come from `results/screening/health.json` (`python bin/study.py --health`).", ""]
    cols = ["", *[sc.upper() for sc in SCENES], "meets goal", "tcn_bn1 gain: meet / miss"]
    out += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    gains = [g for sc in base.values() for r in sc.values()
             if (g := _gain(stress_health(data, r))) is not None]
    for cfg in CHOSEN_CONFIGS:
        runs = data["runs"].get(chosen_key(cfg), {})
        cells, met, total, g_run = [], 0, 0, {True: [], False: []}
        for sc in SCENES:
            ratios = []  # per seed: {scale: run / Base}
            for seed, r in sorted(runs.get(sc, {}).items()):
                b = base.get(sc, {}).get(seed)
                hr, hb = stress_health(data, r), b and stress_health(data, b)
                if hr is None or hb is None:
                    continue
                q = {k: hr["stress"]["scales"][k]["ade"] / hb["stress"]["scales"][k]["ade"]
                     for k in STRESS_GOAL}
                ok = all(q[k] <= STRESS_GOAL[k] for k in STRESS_GOAL)
                if (g := _gain(hr)) is not None:
                    g_run[ok].append(g)
                ratios.append(q)
                met += ok
            total += (n := len(ratios))
            tail = "" if n >= FULL_SEEDS else f" [{n}]"
            cells.append("-" if not n else f"{max(q['2'] for q in ratios):.2f} / "
                         f"{max(q['3'] for q in ratios):.2f}{tail}")
        cells += [f"{met} of {total}" if total else "-",
                  " / ".join(_span(g_run[ok]) for ok in (True, False))]
        out.append(row(f"{_short(cfg)} {CHOSEN} / Base", cells))
    out.append(row(LABELS["base"], ["-"] * 6 + [_span(gains)]))
    return out + [""]


def _span(gains: list[float]) -> str:
    """``"lo-hi"`` of a list of gains, ``"-"`` when empty."""
    return f"{min(gains):.0f}-{max(gains):.0f}" if gains else "-"
