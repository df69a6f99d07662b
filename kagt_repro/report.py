"""docs/RESULTS.md from the committed results: the paper's tables beside ours, the claims.

``render(data)`` (``data`` from ``kagt_repro.aggregate.load``) returns the markdown, a
pure function of what was read (no clock, no machine state: the same results give the same
bytes); ``kagt_repro.figures.figures(data, out_dir)`` draws the PNGs it links.
A cell is ``mean ± sd`` over the seeds found (``[n]`` when fewer than three); AVG and Var
are computed per seed over the five scenes, then over seeds.
"""

from __future__ import annotations

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import (
    FULL_SEEDS,
    NO_ETH,
    SAMPLE_MODELS,
    SAMPLER_NAMES,
    avg_mean,
    best_val,
    lineup,
    paired,
    per_seed,
    reading_key,
    seeds_of,
)
from kagt_repro.cells import head as _head
from kagt_repro.cells import ms as _ms
from kagt_repro.cells import ours
from kagt_repro.cells import pair as _pair
from kagt_repro.cells import paper_pair as _paper_pair
from kagt_repro.cells import row as _row
from kagt_repro.chosen import section as chosen_section
from kagt_repro.claims import section as claims_section
from kagt_repro.field import section as field_section
from kagt_repro.paper import (
    CHOSEN,
    CLAIMS,
    LABELS,
    STUDY,
    TABLE1,
    TABLE2,
    TABLE3,
    TABLE4,
    TABLES,
)
from kagt_repro.paper import label as run_label

FIG_DIR = "figures"  # relative to the markdown file


def _baseline_cells(ev: dict, model: str, a: str, b: str, last: str | None = "var"):
    m = ev["models"].get(model)
    if m is None:
        return None
    cells = [f"{m['scenes'][sc][a]:.2f} / {m['scenes'][sc][b]:.2f}" for sc in SCENES]
    cells.append(f"{m['avg'][a]:.2f} / {m['avg'][b]:.2f}")
    if last == "var":
        va, vb = (m["var"].get(a), m["var"].get(b))
        cells.append("-" if va is None else f"{va:.3f} / {vb:.3f}")
    elif last == "var_all":
        cells.append(f"{m['var_all']['ade']:.2f} / {m['var_all']['fde']:.2f}")
    return cells


BASELINE_ROWS = (("social-stgcnn", "released Social-STGCNN weights"), ("linear", "linear"),
                 ("cv", "constant velocity"), ("scv", "sampled constant velocity"))


# ----------------------------------------------------------------------------- sections


def _table1(data, a="ade", b="fde", sampler="mc", paper=True) -> list[str]:
    out = _head("Var")
    if paper:
        for name, p in TABLE1.items():
            out.append(_row(f"paper: {name}", [_paper_pair(p[sc]) for sc in SCENES]
                            + [_paper_pair(p["avg"]), _paper_pair(p["var"], 3)]))
    ev = data["baselines"].get(sampler)
    for model, label in BASELINE_ROWS if ev else ():
        c = _baseline_cells(ev, model, a, b)
        if c is not None:
            out.append(_row(label, c))
    for key, label in lineup(data, TABLES[1]):
        out.append(_row(label, ours(data, key, a, b, sampler)))
    return out


def _small_table(data, paper_rows: dict, configs) -> list[str]:
    """Each configuration's paper row (once) before its first row of ours."""
    out, shown = _head(None), set()
    for key, label in lineup(data, configs):
        cfg = key.partition("@")[0]
        if cfg in paper_rows and cfg not in shown:
            shown.add(cfg)
            p = paper_rows[cfg]
            out.append(_row(f"paper: {LABELS[cfg].replace(' (ours)', '')}",
                            [_paper_pair(p[sc]) for sc in SCENES] + [_paper_pair(p["avg"])]))
        out.append(_row(label, ours(data, key, "ade", "fde", last="")))
    return out


def _table2(data) -> list[str]:
    out = _head("VarAll")
    for name, p in TABLE2.items():
        out.append(_row(f"paper: {name}", [_paper_pair(p[sc]) for sc in SCENES]
                        + [_paper_pair(p["avg"]), _paper_pair(p["var_all"])]))
    ev = data["baselines"].get("mc")
    if ev and "social-stgcnn" in ev["models"]:
        out.append(_row("released Social-STGCNN weights",
                        _baseline_cells(ev, "social-stgcnn", "var_ade", "var_fde", "var_all")))
    for key, label in lineup(data, TABLES[1]):
        out.append(_row(label, ours(data, key, "var_ade", "var_fde", last="var_all")))
    return out


def _samplers(data) -> list[str]:
    out = ["| model | mc | qmc | coherent |", "|---|---|---|---|"]
    for cfg, label in lineup(data, STUDY):
        cells = []
        for smp in SAMPLER_NAMES:
            pa, pb = per_seed(data, cfg, "ade", smp), per_seed(data, cfg, "fde", smp)
            cells.append(_pair(pa["avg"].values(), pb["avg"].values()))
        out.append(_row(label, cells))
    ev = {s: data["baselines"].get(s) for s in SAMPLER_NAMES}
    if all(ev.values()) and "social-stgcnn" in ev["mc"]["models"]:
        out.append(_row("released Social-STGCNN weights",
                        [f"{ev[s]['models']['social-stgcnn']['avg']['ade']:.2f} / "
                         f"{ev[s]['models']['social-stgcnn']['avg']['fde']:.2f}"
                         for s in SAMPLER_NAMES]))
    if ev["mc"] and "scv" in ev["mc"]["models"]:
        a = ev["mc"]["models"]["scv"]["avg"]
        out.append(_row("sampled constant velocity (its own noise)",
                        [f"{a['ade']:.2f} / {a['fde']:.2f}", "", ""]))
    return out


def _nll(data) -> list[str]:
    out = _head(None)
    for cfg, label in lineup(data, STUDY):
        p = per_seed(data, cfg, "nll")
        out.append(_row(label, [_ms(p[sc].values()) for sc in SCENES]
                        + [_ms(p["avg"].values())]))
    ev = data["baselines"].get("mc")
    if ev and "social-stgcnn" in ev["models"]:
        m = ev["models"]["social-stgcnn"]
        out.append(_row("released Social-STGCNN weights",
                        [f"{m['scenes'][sc]['nll']:.2f}" for sc in SCENES]
                        + [f"{m['avg']['nll']:.2f}"]))
    return out


def _val_table(data) -> list[str]:
    out = _head(None)
    means: dict = {}
    labels = dict(lineup(data, STUDY))
    for cfg, label in labels.items():
        b = best_val(data, cfg)
        out.append(_row(label, [_ms(b[k].values()) for k in (*SCENES, "avg")]))
        means[cfg] = {k: float(np.mean(list(b[k].values()))) for k in (*SCENES, "avg")
                      if b[k]}
    picks = []
    for k in (*SCENES, "avg"):
        have = [c for c in means if k in means[c]]
        if have:
            best = min(have, key=lambda c: means[c][k])
            picks.append(f"{k.upper()}: {labels[best]}")
    if picks:
        out += ["", "Lowest mean validation NLL (the configuration validation would choose): "
                + "; ".join(picks) + "."]
    return out


def _diff_table(data) -> list[str]:
    """Every trained configuration minus the Base, per scene and seed, then over seeds."""
    out = _head("AVG without ETH")
    for cfg, label in lineup(data, STUDY):
        if cfg == "base":
            continue
        name = label.removesuffix(" (ours)")
        for key in ("ade", "fde"):
            d = paired(data, cfg, "base", key)
            out.append(_row(f"{name} - Base, {key.upper()} (m)",
                            [_ms(d[k], 3) for k in (*SCENES, "avg", "avg_no_eth")]))
    return out


def claims(data, reading: str | None = CHOSEN) -> list[tuple[str, str]]:
    """``[(claim, verdict)]``: holds / does not hold / not measurable yet (and why), for the
    KAGT runs of ``reading`` (the default reading's ``*-<reading>_tables``; None: the
    committed study's) against the study's Base. Each claim compares its configurations on
    the seeds that all of them have on all five scenes (paired by seed); each verdict then
    says whether it also holds on the four scenes without ETH (not the paper's protocol:
    ETH's fast walkers dominate the AVG here)."""
    def key(c):
        return reading_key(c, reading)

    def lab(c):
        return run_label(key(c))

    out = []

    def common(cfgs):
        sets = [set(per_seed(data, key(c), "ade")["avg"]) for c in cfgs]
        return sorted(set.intersection(*sets)), [c for c, st in zip(cfgs, sets, strict=True)
                                                 if not st]

    def verdict(cfgs, detail):
        seeds, missing = common(cfgs)
        if missing:
            return ("not measurable yet: no seed with all five scenes for "
                    + ", ".join(lab(c) for c in missing))
        if not seeds:
            return "not measurable yet: no seed has all five scenes for all of them"
        means = {c: avg_mean(data, key(c), "ade", seeds) for c in cfgs}
        ok = min(means, key=means.get) == cfgs[-1]
        rest = {c: avg_mean(data, key(c), "ade", seeds, scenes=NO_ETH) for c in cfgs}
        ok_rest = min(rest, key=rest.get) == cfgs[-1]
        return (("lower" if ok else "not lower") + f" on average here ("
                f"{detail(means, seeds, SCENES)}; seed(s) {', '.join(map(str, seeds))}, each "
                f"with all five scenes). Without ETH {'lower' if ok_rest else 'not lower'} "
                f"({detail(rest, seeds, NO_ETH)}, the other four scenes)")

    def pct(means, seeds, scenes):
        b, k = means["base"], means["st_graph-a0.3"]
        fb = avg_mean(data, "base", "fde", seeds, scenes=scenes)
        fk = avg_mean(data, key("st_graph-a0.3"), "fde", seeds, scenes=scenes)
        return (f"AVG ADE {k:.3f} vs {b:.3f}, {100 * (k - b) / b:+.1f}%; FDE "
                f"{fk:.3f} vs {fb:.3f}, {100 * (fk - fb) / fb:+.1f}%")

    def listing(means, seeds, scenes):
        return "AVG ADE " + ", ".join(f"{lab(c)} {v:.3f}" for c, v in means.items())

    out.append((CLAIMS["kagt_beats_base"], verdict(("base", "st_graph-a0.3"), pct)))
    out.append((CLAIMS["alpha_0.3_best"],
                verdict(("st_graph-a0.1", "st_graph-a0.5", "st_graph-a0.3"), listing)))
    out.append((CLAIMS["st_beats_s_and_t"],
                verdict(("s_graph-a0.3", "t_graph-a0.3", "st_graph-a0.3"), listing)))
    return out


def _provenance(data) -> list[str]:
    seen = {}
    for scenes in data["runs"].values():
        for seeds in scenes.values():
            for r in seeds.values():
                res = r["result"]
                k = (res.get("machine", "?"), res.get("jax", "?"), res.get("commit", "?"))
                seen[k] = seen.get(k, 0) + 1
    for ev in data["baselines"].values():
        p = ev.get("provenance", {})
        k = (p.get("machine", "?"), p.get("jax", "?"), p.get("commit", "?"))
        seen[k] = seen.get(k, 0) + 1
    return [f"- {n} result file(s): machine `{m}`, jax {j}, commit `{c}`"
            for (m, j, c), n in sorted(seen.items())]


def _coverage(data) -> list[str]:
    """Runs per configuration: the Base, the default reading's, then the study's."""
    out = ["| configuration | runs | seeds with all five scenes |", "|---|---|---|"]
    for key, name in lineup(data, STUDY):
        by_scene = data["runs"].get(key, {})
        n = sum(len(v) for v in by_scene.values())
        full = [s for s in seeds_of(data, key) if all(s in by_scene.get(sc, {})
                                                       for sc in SCENES)]
        out.append(f"| {name} | {n} of {5 * FULL_SEEDS} | "
                   f"{', '.join(map(str, full)) or 'none'} |")
    return out


def render(data: dict, figures: bool = True, lead: list[str] | tuple = ()) -> str:
    """The whole of docs/RESULTS.md; ``lead``: the lines of its first section (the five-seed
    claims and models, ``kagt_repro.front.results_lead``)."""
    L = ["# Results: the paper's tables reproduced", "",
         "Written by `python bin/report.py` from the committed results (`results/runs/*/`, "
         "`results/baselines/*.json`); do not edit by hand. Cells: mean ± sd over the seeds "
         "found, `[n]` when fewer than three; AVG and Var per seed over the five scenes, then "
         "over seeds. ADE / FDE in metres, best of 20 samples per pedestrian (the paper's "
         "protocol) unless a table says otherwise. `paper:` rows are the published numbers "
         "(`kagt_repro/paper.py`). Test numbers are reported, never used to choose anything: "
         "checkpoints are chosen by validation NLL, the sampled-CV spreads on the val splits.",
         "", f"The default KAGT reading ({CHOSEN}: what `kagt`, `bin/train.py` and "
         "`configs/kagt.toml` give; docs/screening.md) leads every table; the runs of the "
         "committed study's first reading (issue 8) follow, labelled \"study reading\". Both "
         "use the same Base runs. The tables here use seeds 0-2; the five-seed comparison "
         "of the forecasters is docs/forecaster.md. The paper's own tables disagree once: "
         "KAGT's AVG is 0.41 / 0.71 in its Table I and 0.41 / 0.72 in Tables III and IV, "
         "with the same per-scene cells (they average to 0.412 / 0.712); each `paper:` row "
         "here is its own table's.",
         "", *lead, "## What exists", "", *_coverage(data), "",
         "## The claims' means at seeds 0-2", "",
         "Whether the claimed model has the lowest mean over the seeds 0-2 of the tables: a "
         "point estimate, not a verdict (the intervals below and the five-seed claims above "
         "decide).", ""]
    for reading, name in ((CHOSEN, f"reading {CHOSEN}, the default"), (None, "study reading")):
        for c, v in claims(data, reading):
            L.append(f"- **{c}** ({name}): {v}.")
    L += ["", *claims_section(data), *chosen_section(data)]
    L += ["## Table 1: ADE / FDE, per-agent best of 20", "", *_table1(data), "",
          "## Table 1, joint protocol (per window best of 20)", "",
          *_table1(data, "joint_ade", "joint_fde", paper=False), "",
          "## K = 1, the mean trajectory", "",
          *_table1(data, "mean_ade", "mean_fde", paper=False), "",
          "## Table 2: Var(ADE) / Var(FDE)", "", *_table2(data), "",
          "## Table 3: alpha (and alpha = 0: attention without MMD)", "",
          *_small_table(data, TABLE3, ("base", "st_graph-a0.1", "st_graph-a0.3",
                                       "st_graph-a0.5", "st_graph-a0")), "",
          "## Table 4: which attention graph", "",
          *_small_table(data, TABLE4, ("base", "s_graph-a0.3", "t_graph-a0.3",
                                       "st_graph-a0.3")), "",
          "## Each configuration minus Base, paired by seed", "",
          "Negative: better than the Base. A cell is the mean ± sd over seeds of (config - "
          "Base) for the same seed; AVG over the five scenes, and over the four without ETH "
          "(not the paper's protocol: it shows how much of the AVG is ETH alone).", "",
          *_diff_table(data), "",
          "## Samplers (AVG ADE / FDE, per-agent best of 20)", "",
          "mc: independent per step (the reference's); qmc: randomised Sobol points over each "
          "pedestrian's 24-d future; coherent: one noise draw per sample for all 12 steps "
          "(coherence 1, chosen on the val splits).", "", *_samplers(data), "",
          "## Test NLL (nats per step, mean over pedestrian-windows)", "", *_nll(data), "",
          "## Best validation NLL (what model selection sees)", "",
          "Each run's lowest validation NLL over its 250 epochs (the checkpoint it is tested "
          "with); the val splits are the training scenes' own val files, never the test "
          "scene.", "", *_val_table(data), ""]
    if figures:
        L += ["## Figures", "", "Table 1 (bars: mean over seeds, error bars: sd; the Base, "
              "Table 4's graphs in the default reading and KAGT in the study reading):", "",
              f"![Table 1]({FIG_DIR}/results_table1.png)", "",
              "Validation NLL per configuration (the same series; median over seeds, band: "
              "min to max):", "",
              f"![validation curves]({FIG_DIR}/results_val.png)", "",
              "AVG ADE per sampler (dashed: the sampled constant-velocity baseline):", "",
              f"![samplers]({FIG_DIR}/results_samplers.png)", ""]
        for sc in SCENES:
            if all(data["runs"].get(m, {}).get(sc, {}).get(0) for m in SAMPLE_MODELS):
                L += [f"Sampled futures on {sc} (Figure 3 style; seed 0 of each, fixed test "
                      "windows, the evaluation's samples; dashed: ground truth):", "",
                      f"![samples {sc}]({FIG_DIR}/results_samples_{sc}.png)", ""]
    L += field_section(data)
    L += ["## Where these numbers come from", "", *_provenance(data), ""]
    return "\n".join(L)
