"""Markdown cells of docs/RESULTS.md: ``mean±sd [n]`` over seeds, pairs, rows, headers."""

from __future__ import annotations

import numpy as np

from kagt_jax.config import SCENES
from kagt_jax.study.aggregate import FULL_SEEDS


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
