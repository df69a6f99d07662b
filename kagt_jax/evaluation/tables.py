"""Plain-text tables of ``evaluate`` results: the paper's layout (Table 1 ADE/FDE per scene
and AVG, Table 2 variances), every metric, and the TrajNet++ categories (``--by-category``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from kagt_jax.evaluation.categories import CATEGORIES
from kagt_jax.evaluation.metrics import KDE_LABEL, METRICS


def format_tables(res: dict, protocols: Sequence[str] = ("per-agent",)) -> str:
    """Plain-text tables in the paper's layout (Table 1: ADE/FDE; Table 2: variances)."""
    scenes = res["scenes"]
    k = res["samples"]
    smp = res.get("sampler", "mc")
    if smp != "mc":
        k = f"{k}, {smp} sampler" + (f" (coherence {res['coherence']:g})" if smp == "coherent"
                                      else "")
    lines = []
    w = max(14, max(len(n) for n in res["models"]) + 2)

    def table(title, keys, last, lastfmt, cell):
        rows = [(name, [cell(m["scenes"].get(s), keys) for s in scenes] + [cell(m["avg"], keys)],
                 lastfmt(m, keys)) for name, m in res["models"].items()]
        # 16 columns a cell (18 the last), wider when a value needs it (1000 m and more), so
        # that columns never run together.
        cw = max([16] + [len(c) + 2 for _, cells, _ in rows for c in cells])
        lw = max([18] + [len(x) + 2 for _, _, x in rows])
        head = f"{'Method':<{w}}" + "".join(f"{s.upper():>{cw}}" for s in scenes)
        head += f"{'AVG':>{cw}}{last:>{lw}}"
        lines.extend([title, head, "-" * len(head)])
        for name, cells, lastcell in rows:
            lines.append(f"{name:<{w}}" + "".join(f"{c:>{cw}}" for c in cells)
                         + f"{lastcell:>{lw}}")
        lines.append("")

    def pair(a, b):
        return "-" if (a != a or b != b) else f"{a:.4f}/{b:.4f}"  # NaN: scene(s) missing

    two = lambda d, ks: pair(d[ks[0]], d[ks[1]]) if d else "-"
    t1 = lambda m, ks: pair(m["var"][ks[0]], m["var"][ks[1]])
    for p in protocols:
        if p == "per-agent":
            table(f"Table 1: ADE/FDE (m), per-agent best of {k}", ("ade", "fde"), "Var", t1, two)
        elif p == "joint":
            table(f"Table 1 (joint protocol): ADE/FDE (m), per-window best of {k}",
                  ("joint_ade", "joint_fde"), "Var", t1, two)
    table("ADE/FDE (m), K = 1 mean trajectory", ("mean_ade", "mean_fde"), "Var", t1, two)
    if any(m["avg"].get("nll", float("nan")) == m["avg"].get("nll") for m in
           res["models"].values()):
        one = lambda d, ks: "-" if not d or d.get(ks[0], float("nan")) != d.get(ks[0]) \
            else f"{d[ks[0]]:.4f}"
        table("Test NLL (nats, mean over the 12 steps of each pedestrian-window)", ("nll",),
              "", lambda m, ks: "", one)
    labels = {**{n: METRICS[n].label for n in METRICS}, "kde_nll": KDE_LABEL}
    for name, label in labels.items():
        if all(name in m["avg"] for m in res["models"].values()):
            kk = f"{res['kde_samples']} samples" if name == "kde_nll" else f"best of {k}"
            table(f"{label}, {kk}", (name,), "", lambda m, ks: "",
                  lambda d, ks: "-" if not d or d.get(ks[0]) != d.get(ks[0])
                  else f"{d[ks[0]]:.4f}")
    va = lambda m, ks: pair(m["var_all"]["ade"], m["var_all"]["fde"])
    table(f"Table 2: Var(ADE)/Var(FDE) (m), per-agent best of {k}", ("var_ade", "var_fde"),
          "VarAll", va, two)
    return "\n".join(lines)


def format_category_tables(res: dict) -> str:
    """``--by-category``: per model, one row per TrajNet++ category (pooled over the scenes)
    with its pedestrian count, best-of-K ADE/FDE, K = 1 ADE/FDE and every metric evaluated."""
    k = res["samples"]
    cols = [("n_peds", "peds", "{:.0f}"), ("ade", "ADE", "{:.3f}"), ("fde", "FDE", "{:.3f}"),
            ("mean_ade", "ADE K=1", "{:.3f}"), ("mean_fde", "FDE K=1", "{:.3f}"),
            *[(m, m, "{:.3f}") for m in (*res.get("metrics", ()), "kde_nll")]]
    lines = [f"By TrajNet++ category (pooled over {', '.join(res['scenes'])}; best of {k})"]
    for name, m in res["models"].items():
        cats = m.get("categories", {}).get("all", {})
        have = [c for c in cols if any(c[0] in s for s in cats.values())]
        head = f"{name:<14}" + "".join(f"{h:>10}" for _, h, _ in have)
        lines += ["", head, "-" * len(head)]
        for cat in CATEGORIES:
            if cat in cats:
                s = cats[cat]
                cell = lambda key, fmt, s=s: "-" if not math.isfinite(s.get(key, math.nan)) \
                    else fmt.format(s[key])
                lines.append(f"{cat:<14}" + "".join(f"{cell(key, fmt):>10}"
                                                    for key, _, fmt in have))
    return "\n".join(lines) + "\n"
