"""docs/RESULTS.md from the committed results: the paper's tables beside ours, the claims.

``load(root)`` reads ``<root>/runs/*/`` (the study's run folders: ``result.json``,
``metrics.jsonl``, ``config.json``) and ``<root>/baselines/<sampler>.json``;
``render(data)`` returns the markdown, a pure function of what was read (no clock, no
machine state: the same results give the same bytes); ``figures(data, out_dir)`` draws the
PNGs it links (matplotlib). A cell is ``mean ± sd`` over the seeds found (``[n]`` when fewer
than three); AVG and Var are computed per seed over the five scenes, then over seeds.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import scene_key
from kagt_jax.evaluation.plots import _pyplot, draw_moment, scene_extent
from kagt_jax.evaluation.predict import Predictor
from kagt_jax.model.sampling import SAMPLERS
from kagt_jax.study.paper import (
    CLAIMS,
    LABELS,
    STUDY,
    TABLE1,
    TABLE2,
    TABLE3,
    TABLE4,
    TABLES,
    config_of,
)

STUDY_SEEDS = (0, 1, 2)
FULL_SEEDS = len(STUDY_SEEDS)
FIG_DIR = "figures"  # relative to the markdown file
NO_ETH = tuple(sc for sc in SCENES if sc != "eth")  # the AVG without ETH's fast walkers


# ----------------------------------------------------------------------------- reading


def load(root: str | Path = "results", seeds=STUDY_SEEDS) -> dict:
    """``{"runs": {config: {scene: {seed: run}}}, "baselines": {sampler: eval json}}``, the
    runs of the study's ``seeds`` only (extra seeds of a diagnostic are left out)."""
    root = Path(root)
    runs: dict = {}
    for f in sorted((root / "runs").iterdir()) if (root / "runs").is_dir() else []:
        key = config_of(f.name)
        if key is None or not (f / "result.json").is_file():
            continue
        res = json.loads((f / "result.json").read_text())
        cfg = json.loads((f / "config.json").read_text())
        val = []
        if (f / "metrics.jsonl").is_file():
            for line in (f / "metrics.jsonl").read_text().splitlines():
                if line.strip():
                    val.append(json.loads(line)["val_loss"])
        seed = int(cfg["train"]["seed"])
        if seed not in seeds:
            continue
        runs.setdefault(key, {}).setdefault(cfg["scene"], {})[seed] = {
            "name": f.name, "result": res, "val": val}
    base = {}
    for f in sorted((root / "baselines").glob("*.json")) if (root / "baselines").is_dir() else []:
        base[f.stem] = json.loads(f.read_text())
    return {"runs": runs, "baselines": base, "root": str(root)}


def _metric(run: dict, key: str, sampler: str = "mc") -> float:
    r = run["result"]
    if sampler != "mc":
        r = r.get("samplers", {}).get(sampler, {})
    v = r.get(key)
    return float("nan") if v is None else float(v)


def seeds_of(data: dict, config: str) -> list[int]:
    by_scene = data["runs"].get(config, {})
    return sorted({s for sc in by_scene.values() for s in sc})


def _by_seed(data: dict, config: str, value) -> dict:
    """``{scene: {seed: value(run)}}`` (runs where ``value`` gives None are left out) plus
    ``"avg"``/``"var"``: ``{seed: value}`` over the seeds that have all five scenes."""
    by_scene = data["runs"].get(config, {})
    out = {sc: {s: v for s, r in by_scene.get(sc, {}).items() if (v := value(r)) is not None}
           for sc in SCENES}
    full = [s for s in seeds_of(data, config) if all(s in out[sc] for sc in SCENES)]
    out["avg"] = {s: float(np.mean([out[sc][s] for sc in SCENES])) for s in full}
    out["var"] = {s: float(np.var([out[sc][s] for sc in SCENES])) for s in full}
    return out


def per_seed(data: dict, config: str, key: str, sampler: str = "mc") -> dict:
    """``_by_seed`` of the result ``key`` under ``sampler``."""
    return _by_seed(data, config, lambda r: _metric(r, key, sampler))


def _var_all(data: dict, config: str, which: str) -> dict:
    """Table 2's VarAll per seed, pooled from each scene's (value, Var, pedestrian count)."""
    by_scene = data["runs"].get(config, {})
    out = {}
    for s in seeds_of(data, config):
        if not all(s in by_scene.get(sc, {}) for sc in SCENES):
            continue
        rs = [by_scene[sc][s]["result"] for sc in SCENES]
        if any("n_peds" not in r for r in rs):
            continue
        n = np.array([r["n_peds"] for r in rs], float)
        m = np.array([r[which] for r in rs])
        v = np.array([r[f"var_{which}"] for r in rs])
        pooled = (n * (v * v + m * m)).sum() / n.sum() - ((n * m).sum() / n.sum()) ** 2
        out[s] = float(math.sqrt(max(pooled, 0.0)))
    return out


# ----------------------------------------------------------------------------- formatting


def _ms(vals, digits: int = 2) -> str:
    v = [x for x in vals if x == x]
    if not v:
        return "-"
    m = float(np.mean(v))
    if len(v) == 1:
        return f"{m:.{digits}f} [1]"
    sd = float(np.std(v, ddof=1))
    tail = "" if len(v) >= FULL_SEEDS else f" [{len(v)}]"
    return f"{m:.{digits}f}±{sd:.{digits}f}{tail}"


def _pair(a, b, digits: int = 2) -> str:
    x, y = _ms(a, digits), _ms(b, digits)
    return "-" if x == "-" else f"{x} / {y}"


def _paper_pair(p, digits: int = 2) -> str:
    return f"{p[0]:.{digits}f} / {p[1]:.{digits}f}"


def _row(name: str, cells: list[str]) -> str:
    return "| " + " | ".join([name, *cells]) + " |"


def _head(last: str | None) -> list[str]:
    cols = ["", *[s.upper() for s in SCENES], "AVG"] + ([last] if last else [])
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def _ours(data: dict, config: str, a: str, b: str, sampler: str = "mc", last: str = "var"):
    pa, pb = per_seed(data, config, a, sampler), per_seed(data, config, b, sampler)
    cells = [_pair(pa[sc].values(), pb[sc].values()) for sc in SCENES]
    cells.append(_pair(pa["avg"].values(), pb["avg"].values()))
    if last == "var":
        cells.append(_pair(pa["var"].values(), pb["var"].values(), 3))
    elif last == "var_all":
        cells.append(_pair(_var_all(data, config, "ade").values(),
                           _var_all(data, config, "fde").values()))
    return cells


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
    for cfg in TABLES[1]:
        out.append(_row(LABELS[cfg], _ours(data, cfg, a, b, sampler)))
    return out


def _small_table(data, paper_rows: dict, configs) -> list[str]:
    out = _head(None)
    for cfg in configs:
        if cfg in paper_rows:
            p = paper_rows[cfg]
            out.append(_row(f"paper: {LABELS[cfg].replace(' (ours)', '')}",
                            [_paper_pair(p[sc]) for sc in SCENES] + [_paper_pair(p["avg"])]))
        out.append(_row(LABELS[cfg], _ours(data, cfg, "ade", "fde", last="")))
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
    for cfg in TABLES[1]:
        out.append(_row(LABELS[cfg], _ours(data, cfg, "var_ade", "var_fde", last="var_all")))
    return out


def _samplers(data) -> list[str]:
    out = ["| model | mc | qmc | coherent |", "|---|---|---|---|"]
    cfgs = [c for c in STUDY if data["runs"].get(c)]
    for cfg in cfgs:
        cells = []
        for smp in SAMPLER_NAMES:
            pa, pb = per_seed(data, cfg, "ade", smp), per_seed(data, cfg, "fde", smp)
            cells.append(_pair(pa["avg"].values(), pb["avg"].values()))
        out.append(_row(LABELS[cfg], cells))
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
    for cfg in STUDY:
        if data["runs"].get(cfg):
            p = per_seed(data, cfg, "nll")
            out.append(_row(LABELS[cfg], [_ms(p[sc].values()) for sc in SCENES]
                            + [_ms(p["avg"].values())]))
    ev = data["baselines"].get("mc")
    if ev and "social-stgcnn" in ev["models"]:
        m = ev["models"]["social-stgcnn"]
        out.append(_row("released Social-STGCNN weights",
                        [f"{m['scenes'][sc]['nll']:.2f}" for sc in SCENES]
                        + [f"{m['avg']['nll']:.2f}"]))
    return out


def best_val(data: dict, config: str) -> dict:
    """``_by_seed`` of each run's lowest validation NLL: what choosing a checkpoint, or a
    configuration, on val sees."""
    return _by_seed(data, config, lambda r: min(r["val"]) if r["val"] else None)


def _val_table(data) -> list[str]:
    out = _head(None)
    means: dict = {}
    for cfg in STUDY:
        if data["runs"].get(cfg):
            b = best_val(data, cfg)
            out.append(_row(LABELS[cfg], [_ms(b[k].values()) for k in (*SCENES, "avg")]))
            means[cfg] = {k: float(np.mean(list(b[k].values()))) for k in (*SCENES, "avg")
                          if b[k]}
    picks = []
    for k in (*SCENES, "avg"):
        have = [c for c in means if k in means[c]]
        if have:
            best = min(have, key=lambda c: means[c][k])
            picks.append(f"{k.upper()}: {LABELS[best]}")
    if picks:
        out += ["", "Lowest mean validation NLL (the configuration validation would choose): "
                + "; ".join(picks) + "."]
    return out


def paired(data, a_cfg: str, b_cfg: str, key: str) -> dict:
    """``{scene, "avg" or "avg_no_eth": [a - b per seed present in both]}``. ``avg_no_eth``
    averages the four scenes other than eth per seed (seeds with those four in both)."""
    pa, pb = per_seed(data, a_cfg, key), per_seed(data, b_cfg, key)
    out = {k: [pa[k][s] - pb[k][s] for s in sorted(pa[k]) if s in pb[k]]
           for k in (*SCENES, "avg")}
    seeds = sorted(set.intersection(*[set(pa[sc]) & set(pb[sc]) for sc in NO_ETH]))
    out["avg_no_eth"] = [float(np.mean([pa[sc][s] - pb[sc][s] for sc in NO_ETH]))
                         for s in seeds]
    return out


def _diff_table(data) -> list[str]:
    """Every trained configuration minus the Base, per scene and seed, then over seeds."""
    out = _head("AVG without ETH")
    for cfg in STUDY:
        if cfg == "base" or cfg not in data["runs"]:
            continue
        name = LABELS[cfg].removesuffix(" (ours)")
        for key in ("ade", "fde"):
            d = paired(data, cfg, "base", key)
            out.append(_row(f"{name} - Base, {key.upper()} (m)",
                            [_ms(d[k], 3) for k in (*SCENES, "avg", "avg_no_eth")]))
    return out


def _avg_mean(data, cfg, key, seeds, sampler="mc", scenes=SCENES):
    """Mean over ``seeds`` of the per-seed AVG over ``scenes`` (seeds with all of them)."""
    ps = per_seed(data, cfg, key, sampler)
    v = [float(np.mean([ps[sc][s] for sc in scenes])) for s in seeds
         if all(s in ps[sc] for sc in scenes)]
    return float(np.mean(v)) if v else float("nan")


def claims(data) -> list[tuple[str, str]]:
    """``[(claim, verdict)]``: holds / does not hold / not measurable yet (and why). Each
    claim compares its configurations on the seeds that all of them have on all five scenes
    (paired by seed); each verdict then says whether it also holds on the four scenes
    without ETH (not the paper's protocol: ETH's fast walkers dominate the AVG here)."""
    out = []

    def common(cfgs):
        sets = [set(per_seed(data, c, "ade")["avg"]) for c in cfgs]
        return sorted(set.intersection(*sets)), [c for c, st in zip(cfgs, sets, strict=True)
                                                 if not st]

    def verdict(cfgs, detail):
        seeds, missing = common(cfgs)
        if missing:
            return ("not measurable yet: no seed with all five scenes for "
                    + ", ".join(LABELS[c] for c in missing))
        if not seeds:
            return "not measurable yet: no seed has all five scenes for all of them"
        means = {c: _avg_mean(data, c, "ade", seeds) for c in cfgs}
        ok = min(means, key=means.get) == cfgs[-1]
        rest = {c: _avg_mean(data, c, "ade", seeds, scenes=NO_ETH) for c in cfgs}
        ok_rest = min(rest, key=rest.get) == cfgs[-1]
        return (("holds" if ok else "does not hold") + f" here ({detail(means, seeds, SCENES)}; "
                f"seed(s) {', '.join(map(str, seeds))}, each with all five scenes). Without "
                f"ETH it {'holds' if ok_rest else 'does not hold'} "
                f"({detail(rest, seeds, NO_ETH)}, the other four scenes)")

    def pct(means, seeds, scenes):
        b, k = means["base"], means["st_graph-a0.3"]
        fb = _avg_mean(data, "base", "fde", seeds, scenes=scenes)
        fk = _avg_mean(data, "st_graph-a0.3", "fde", seeds, scenes=scenes)
        return (f"AVG ADE {k:.3f} vs {b:.3f}, {100 * (k - b) / b:+.1f}%; FDE "
                f"{fk:.3f} vs {fb:.3f}, {100 * (fk - fb) / fb:+.1f}%")

    def listing(means, seeds, scenes):
        return "AVG ADE " + ", ".join(f"{LABELS[c]} {v:.3f}" for c, v in means.items())

    out.append((CLAIMS["kagt_beats_base"], verdict(("base", "st_graph-a0.3"), pct)))
    out.append((CLAIMS["alpha_0.3_best"],
                verdict(("st_graph-a0.1", "st_graph-a0.5", "st_graph-a0.3"), listing)))
    out.append((CLAIMS["st_beats_s_and_t"],
                verdict(("s_graph-a0.3", "t_graph-a0.3", "st_graph-a0.3"), listing)))
    return out


def _provenance(data) -> list[str]:
    seen = {}
    for by_scene in data["runs"].values():
        for by_seed in by_scene.values():
            for r in by_seed.values():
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
    out = ["| configuration | runs | seeds with all five scenes |", "|---|---|---|"]
    for cfg in STUDY:
        by_scene = data["runs"].get(cfg, {})
        n = sum(len(v) for v in by_scene.values())
        full = [s for s in seeds_of(data, cfg) if all(s in by_scene.get(sc, {})
                                                       for sc in SCENES)]
        out.append(f"| {LABELS[cfg]} | {n} of {5 * FULL_SEEDS} | "
                   f"{', '.join(map(str, full)) or 'none'} |")
    return out


def render(data: dict, figures: bool = True) -> str:
    """The whole of docs/RESULTS.md."""
    L = ["# Results: the paper's tables reproduced", "",
         "Written by `python bin/report.py` from the committed results (`results/runs/*/`, "
         "`results/baselines/*.json`); do not edit by hand. Cells: mean ± sd over the seeds "
         "found, `[n]` when fewer than three; AVG and Var per seed over the five scenes, then "
         "over seeds. ADE / FDE in metres, best of 20 samples per pedestrian (the paper's "
         "protocol) unless a table says otherwise. `paper:` rows are the published numbers "
         "(`kagt_jax/paper.py`). Test numbers are reported, never used to choose anything: "
         "checkpoints are chosen by validation NLL, the sampled-CV spreads on the val splits.",
         "", "## What exists", "", *_coverage(data), "", "## Claims", ""]
    for c, v in claims(data):
        L.append(f"- **{c}**: {v}.")
    L += ["", "## Table 1: ADE / FDE, per-agent best of 20", "", *_table1(data), "",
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
        L += ["## Figures", "", "Table 1 (bars: mean over seeds, error bars: sd):", "",
              f"![Table 1]({FIG_DIR}/results_table1.png)", "",
              "Validation NLL per configuration (median over seeds, band: min to max):", "",
              f"![validation curves]({FIG_DIR}/results_val.png)", "",
              "AVG ADE per sampler (dashed: the sampled constant-velocity baseline):", "",
              f"![samplers]({FIG_DIR}/results_samplers.png)", ""]
        for sc in SCENES:
            if all(data["runs"].get(m, {}).get(sc, {}).get(0) for m in ("base",
                                                                         "st_graph-a0.3")):
                L += [f"Sampled futures on {sc} (Figure 3 style; seed 0 of each, fixed test "
                      "windows, the evaluation's samples; dashed: ground truth):", "",
                      f"![samples {sc}]({FIG_DIR}/results_samples_{sc}.png)", ""]
    L += ["## Where these numbers come from", "", *_provenance(data), ""]
    return "\n".join(L)


# ----------------------------------------------------------------------------- figures


def figures(data: dict, out_dir: str | Path) -> list[Path]:
    """``results_table1.png`` (bars with seed error bars) and ``results_val.png``
    (validation NLL per configuration and scene: mean over seeds, min-max band)."""
    plt = _pyplot()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), dpi=110)
    cols = [*SCENES, "avg"]
    x = np.arange(len(cols))
    rows = [c for c in STUDY if data["runs"].get(c)]
    width = 0.8 / max(1, len(rows))
    for ax, key in zip(axes, ("ade", "fde"), strict=True):
        for i, cfg in enumerate(rows):
            p = per_seed(data, cfg, key)
            m = [np.mean(list(p[c].values())) if p[c] else np.nan for c in cols]
            e = [np.std(list(p[c].values()), ddof=1) if len(p[c]) > 1 else 0 for c in cols]
            ax.bar(x + (i - (len(rows) - 1) / 2) * width, m, width, yerr=e, capsize=2,
                   label=LABELS[cfg])
        ax.set_xticks(x, [c.upper() for c in cols])
        ax.set_ylabel(f"{key.upper()} (m)")
    axes[0].legend(fontsize=7)
    written.append(_save(plt, fig, out_dir / "results_table1.png"))
    fig, axes = plt.subplots(1, len(SCENES), figsize=(15, 3.2), dpi=100, sharey=True)
    for ax, sc in zip(axes, SCENES, strict=True):
        for cfg in rows:
            curves = [r["val"] for r in data["runs"][cfg].get(sc, {}).values() if r["val"]]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            a = np.array([c[:n] for c in curves])
            ep = np.arange(n)
            ax.plot(ep, np.median(a, 0), lw=1, label=LABELS[cfg])
            ax.fill_between(ep, a.min(0), a.max(0), alpha=0.2)
        ax.set_title(sc)
        ax.set_ylim(-2.2, 0.5)
        ax.set_xlabel("epoch")
    axes[0].set_ylabel("validation NLL")
    seen = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    axes[0].legend(list(seen.values()), list(seen), fontsize=6)
    written.append(_save(plt, fig, out_dir / "results_val.png"))
    written.append(sampler_figure(data, out_dir))
    written += sample_figures(data, out_dir)
    return written


SAMPLE_FIGURE_WINDOWS = 3  # test windows per scene in results_samples_<scene>.png


def sample_windows(split, k: int = SAMPLE_FIGURE_WINDOWS) -> list[int]:
    """Fixed test windows for the sample pictures: evenly spread over the windows with 3 to 6
    pedestrians (busy enough to show interaction, few enough to read)."""
    cand = np.flatnonzero((split.n >= 3) & (split.n <= 6))
    if len(cand) == 0:
        cand = np.arange(split.num_windows)
    return sorted({int(cand[i]) for i in np.linspace(0, len(cand) - 1, k + 2)[1:-1].round()
                   .astype(int)})


def sample_figures(data: dict, out_dir: Path, models=("base", "st_graph-a0.3"), seed: int = 0,
                   samples: int = 20) -> list[Path]:
    """``results_samples_<scene>.png``: for each scene where every one of ``models`` has its
    ``seed`` run, the futures each samples for ``sample_windows`` (Figure 3 of the paper:
    Base vs KAGT vs the ground truth), drawn with the evaluation's key and window index."""
    plt = _pyplot()
    out = []
    for sc in SCENES:
        runs = [data["runs"].get(m, {}).get(sc, {}).get(seed) for m in models]
        if any(r is None for r in runs):
            continue
        preds = [Predictor.from_run(Path(data["root"]) / "runs" / r["name"]) for r in runs]
        split = load_split(sc, "test")
        wins = sample_windows(split)
        key = scene_key(0, sc)
        fig, axes = plt.subplots(len(wins), len(models), figsize=(5 * len(models),
                                                                  3.6 * len(wins)),
                                 dpi=90, squeeze=False)
        for i, w in enumerate(wins):
            n = int(split.n[w])
            pos = split.pos[w, :, :n].transpose(1, 0, 2)
            smp = [p.predict(pos[:, :8], samples, key, window_id=w).samples for p in preds]
            ext = scene_extent(pos[:, :8], np.concatenate(smp, axis=0), pos[:, 8:])
            for j, (m, sm) in enumerate(zip(models, smp, strict=True)):
                draw_moment(axes[i, j], pos[:, :8], sm, pos[:, 8:], f"{LABELS[m]}, {sc} "
                            f"test window {w}, seed {seed}", ext, legend=False)
        out.append(_save(plt, fig, out_dir / f"results_samples_{sc}.png"))
    return out


def sampler_figure(data: dict, out_dir: Path) -> Path:
    """``results_samplers.png``: AVG per-agent ADE of each model under each sampler."""
    plt = _pyplot()
    rows = []
    for cfg in STUDY:
        v = [list(per_seed(data, cfg, "ade", s)["avg"].values()) for s in SAMPLER_NAMES]
        if all(v):
            rows.append((LABELS[cfg], [float(np.mean(x)) for x in v]))
    ev = data["baselines"]
    if all(s in ev for s in SAMPLER_NAMES):
        rows.append(("released weights", [ev[s]["models"]["social-stgcnn"]["avg"]["ade"]
                                          for s in SAMPLER_NAMES]))
    fig, ax = plt.subplots(figsize=(7, 3.2), dpi=110)
    x = np.arange(len(rows))
    for i, s in enumerate(SAMPLER_NAMES):
        ax.bar(x + (i - 1) * 0.27, [r[1][i] for r in rows], 0.27, label=s)
    if "mc" in ev and "scv" in ev["mc"]["models"]:
        ax.axhline(ev["mc"]["models"]["scv"]["avg"]["ade"], color="black", ls="--", lw=1,
                   label="sampled constant velocity")
    ax.set_xticks(x, [r[0] for r in rows], fontsize=7)
    ax.set_ylabel("AVG ADE (m), best of 20")
    ax.legend(fontsize=7)
    return _save(plt, fig, out_dir / "results_samplers.png")


SAMPLER_NAMES = tuple(SAMPLERS)


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
