"""docs/RESULTS.md's field metrics (issue 21): collisions, TCC, KDE-NLL and the miss rate of
every committed model and baseline, and best-of-20 ADE/FDE per TrajNet++ category.

Runs: each configuration's AVG over the five scenes per seed, then mean over the seeds that
have all five (``aggregate.per_seed``); baselines and the released weights: the committed
``results/baselines/mc.json`` (one deterministic evaluation each). Categories pool a run's
pedestrians over the five scenes (pedestrian-weighted), per seed, then mean over seeds.
"""

from __future__ import annotations

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import lineup, per_seed, seeds_of
from kagt_repro.cells import ms, row
from kagt_repro.paper import STUDY

COLUMNS = (("ade", "ADE"), ("fde", "FDE"), ("miss_rate", "miss"), ("col1", "Col-I"),
           ("col1_k1", "Col-I K=1"), ("col2", "Col-II"), ("col2_k1", "Col-II K=1"),
           ("col", "COL"), ("tcc", "TCC"), ("kde_nll", "KDE-NLL"))
CATEGORIES = ("static", "linear", "interacting", "non-linear")
BASELINES = (("social-stgcnn", "released Social-STGCNN weights"), ("linear", "linear"),
             ("cv", "constant velocity"), ("scv", "sampled constant velocity"))


def _configs(data):
    return lineup(data, STUDY)


def _fmt(v, key: str) -> str:
    return "-" if v is None or v != v else (f"{v:.3f}" if key != "kde_nll" else f"{v:.2f}")


def field_table(data) -> list[str]:
    out = ["| model | " + " | ".join(h for _, h in COLUMNS) + " |",
           "|---|" + "---|" * len(COLUMNS)]
    ev = data["baselines"].get("mc", {}).get("models", {})
    for name, label in BASELINES:
        if name in ev and "col1" in ev[name]["avg"]:
            out.append(row(label, [_fmt(ev[name]["avg"].get(k), k) for k, _ in COLUMNS]))
    for cfg, label in _configs(data):
        cells = []
        for k, _ in COLUMNS:
            v = list(per_seed(data, cfg, k)["avg"].values())
            cells.append(ms(v, 2 if k == "kde_nll" else 3))
        out.append(row(label, cells))
    return out


def _pooled(data, cfg, cat, key):
    """Per seed with all five scenes: the pedestrian-weighted mean of ``key`` over the
    scenes' pedestrians of category ``cat``."""
    out = []
    by_scene = data["runs"].get(cfg, {})
    for s in seeds_of(data, cfg):
        rs = [by_scene.get(sc, {}).get(s) for sc in SCENES]
        if any(r is None or "categories" not in r["result"] for r in rs):
            continue
        cs = [r["result"]["categories"].get(cat) for r in rs]
        n = np.array([c["n_peds"] if c else 0 for c in cs], float)
        if n.sum() == 0:
            continue
        out.append(float(sum(c[key] * c["n_peds"] for c in cs if c) / n.sum()))
    return out


def category_table(data) -> list[str]:
    ev = data["baselines"].get("mc", {}).get("models", {})
    counts = None
    for cfg, _ in _configs(data):
        for s in seeds_of(data, cfg):
            rs = [data["runs"][cfg].get(sc, {}).get(s) for sc in SCENES]
            if all(r and "categories" in r["result"] for r in rs):
                counts = {c: sum(r["result"]["categories"].get(c, {}).get("n_peds", 0)
                                 for r in rs) for c in CATEGORIES}
                break
        if counts:
            break
    head = " | ".join(f"{c} ({counts[c]:.0f})" if counts else c for c in CATEGORIES)
    out = [f"| model | {head} |", "|---|" + "---|" * len(CATEGORIES)]
    for name, label in BASELINES:
        cats = ev.get(name, {}).get("categories", {}).get("all")
        if cats:
            out.append(row(label, [f"{cats[c]['ade']:.2f} / {cats[c]['fde']:.2f}" if c in cats
                                   else "-" for c in CATEGORIES]))
    for cfg, label in _configs(data):
        cells = []
        for c in CATEGORIES:
            a, f = _pooled(data, cfg, c, "ade"), _pooled(data, cfg, c, "fde")
            cells.append("-" if not a else f"{ms(a)} / {ms(f)}")
        out.append(row(label, cells))
    return out


def section(data) -> list[str]:
    return ["## Field metrics (issue 21)", "",
            "AVG over the five test scenes. miss: share of pedestrians whose best-of-20 FDE "
            "exceeds 1 m; Col-I / Col-II: TrajNet++'s collision rates (within 0.2 m of "
            "another pedestrian's prediction / true path, segments checked at their "
            "midpoints), over the 20 samples and on the K = 1 mean prediction; COL: "
            "EigenTrajectory's share of samples within 0.2 m of another's; TCC: correlation "
            "of the best-FDE sample with the truth; KDE-NLL: nats, a Gaussian KDE of 1000 "
            "samples of their own (none for the deterministic baselines). Definitions: "
            "docs/decisions.md, \"Field metrics\". The committed runs were re-evaluated for "
            "them, not retrained (`python bin/study.py --field-metrics`).", "",
            *field_table(data), "",
            "## ADE / FDE per TrajNet++ category (issue 21)", "",
            "Each test pedestrian's category from its ground truth (static: moves < 1 m; "
            "linear: constant velocity ends within 0.5 m; interacting: a neighbour within 5 m "
            "and 15 degrees ahead; non-linear: the rest; in brackets the pedestrians over the "
            "five scenes), best of 20, pooled over the scenes' pedestrians (univ holds most "
            "of them, so ETH's blow-ups hardly show here: see the AVG above).", "",
            *category_table(data), ""]
