"""Markdown cells of docs/RESULTS.md: ``mean±sd [n]`` over seeds, pairs, rows, headers."""

from __future__ import annotations

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import FULL_SEEDS, per_seed, var_all


def ms(vals, digits: int = 2) -> str:
    v = [x for x in vals if x == x]
    if not v:
        return "-"
    m = float(np.mean(v))
    if len(v) == 1:
        return f"{m:.{digits}f} [1]"
    sd = float(np.std(v, ddof=1))
    tail = "" if len(v) >= FULL_SEEDS else f" [{len(v)}]"
    return f"{m:.{digits}f}±{sd:.{digits}f}{tail}"


def pair(a, b, digits: int = 2) -> str:
    x, y = ms(a, digits), ms(b, digits)
    return "-" if x == "-" else f"{x} / {y}"


def paper_pair(p, digits: int = 2) -> str:
    return f"{p[0]:.{digits}f} / {p[1]:.{digits}f}"


def row(name: str, cells: list[str]) -> str:
    return "| " + " | ".join([name, *cells]) + " |"


def head(last: str | None) -> list[str]:
    cols = ["", *[s.upper() for s in SCENES], "AVG"] + ([last] if last else [])
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def ours(data: dict, config: str, a: str, b: str, sampler: str = "mc", last: str = "var"):
    """A configuration's row cells: ``a / b`` per scene and AVG (mean±sd over seeds), then
    ``last``: "var" (Table 1's Var), "var_all" (Table 2's VarAll) or "" (none)."""
    pa, pb = per_seed(data, config, a, sampler), per_seed(data, config, b, sampler)
    cells = [pair(pa[sc].values(), pb[sc].values()) for sc in SCENES]
    cells.append(pair(pa["avg"].values(), pb["avg"].values()))
    if last == "var":
        cells.append(pair(pa["var"].values(), pb["var"].values(), 3))
    elif last == "var_all":
        cells.append(pair(var_all(data, config, "ade").values(),
                           var_all(data, config, "fde").values()))
    return cells
