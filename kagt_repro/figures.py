"""The figures docs/RESULTS.md links (matplotlib): Table 1 bars, validation curves, samplers,
and sampled futures of committed runs (Figure 3 style)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import scene_key
from kagt_jax.evaluation.plots import _pyplot, draw_moment, scene_extent
from kagt_jax.evaluation.predict import Predictor
from kagt_repro.aggregate import SAMPLE_MODELS, SAMPLER_NAMES, lineup, per_seed
from kagt_repro.paper import STUDY, label

FIGURE_CONFIGS = ("base", "st_graph-a0.3", "s_graph-a0.3", "t_graph-a0.3")


def figure_rows(data: dict) -> list[tuple[str, str]]:
    """The series of the Table 1 and validation figures: the Base and Table 4's graphs in
    the default reading, and KAGT in the study reading for contrast (the other study rows
    are in the tables: 13 series would not read)."""
    return [(k, n) for k, n in lineup(data, FIGURE_CONFIGS)
            if "@" in k or k in ("base", "st_graph-a0.3")]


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
    rows = figure_rows(data)
    width = 0.8 / max(1, len(rows))
    for ax, key in zip(axes, ("ade", "fde"), strict=True):
        for i, (cfg, name) in enumerate(rows):
            p = per_seed(data, cfg, key)
            m = [np.mean(list(p[c].values())) if p[c] else np.nan for c in cols]
            e = [np.std(list(p[c].values()), ddof=1) if len(p[c]) > 1 else 0 for c in cols]
            ax.bar(x + (i - (len(rows) - 1) / 2) * width, m, width, yerr=e, capsize=2,
                   label=name)
        ax.set_xticks(x, [c.upper() for c in cols])
        ax.set_ylabel(f"{key.upper()} (m)")
    axes[0].legend(fontsize=7)
    written.append(_save(plt, fig, out_dir / "results_table1.png"))
    fig, axes = plt.subplots(1, len(SCENES), figsize=(15, 3.2), dpi=100, sharey=True)
    for ax, sc in zip(axes, SCENES, strict=True):
        for cfg, name in rows:
            curves = [r["val"] for r in data["runs"][cfg].get(sc, {}).values() if r["val"]]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            a = np.array([c[:n] for c in curves])
            ep = np.arange(n)
            ax.plot(ep, np.median(a, 0), lw=1, label=name)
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


def sample_figures(data: dict, out_dir: Path, models=SAMPLE_MODELS, seed: int = 0,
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
        key = scene_key(0, sc, streams=1)  # the committed runs' evaluation draws
        fig, axes = plt.subplots(len(wins), len(models), figsize=(5 * len(models),
                                                                  3.6 * len(wins)),
                                 dpi=90, squeeze=False)
        for i, w in enumerate(wins):
            pos = split.world(w).transpose(1, 0, 2)
            smp = [p.predict(pos[:, :8], samples, key, window_id=w).samples for p in preds]
            ext = scene_extent(pos[:, :8], np.concatenate(smp, axis=0), pos[:, 8:])
            for j, (m, sm) in enumerate(zip(models, smp, strict=True)):
                draw_moment(axes[i, j], pos[:, :8], sm, pos[:, 8:], f"{label(m)}, {sc} "
                            f"test window {w}, seed {seed}", ext, legend=False)
        out.append(_save(plt, fig, out_dir / f"results_samples_{sc}.png"))
    return out


def sampler_figure(data: dict, out_dir: Path) -> Path:
    """``results_samplers.png``: AVG per-agent ADE of each model under each sampler."""
    plt = _pyplot()
    rows = []
    for cfg, name in lineup(data, STUDY):
        v = [list(per_seed(data, cfg, "ade", s)["avg"].values()) for s in SAMPLER_NAMES]
        if all(v):
            rows.append((name, [float(np.mean(x)) for x in v]))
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



def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
