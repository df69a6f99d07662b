"""Issue 49, a direction: more rotated and mirrored training copies for the set head
(``SetConfig.copies``; the search covered 1 and 2 only, for its cost), screened on validation
(docs/decisions.md, "More training copies for the set").

The cells and the fit are ``kagt_repro.set_speed``'s (``screen_cell``: the head fitted on
the frozen committed KAGT rb run, val stress test, test numbers shown, never used);
``copies2``, today's head, is that screening's ``control`` (the same ``SetConfig()``, whose
fit has not changed since: read from ``results/set_speed``, not copied).
"""

from __future__ import annotations

from pathlib import Path

from kagt_jax.config import REPO_ROOT
from kagt_jax.model.sample_set import SetConfig
from kagt_repro import set_speed

OUT = REPO_ROOT / "results" / "set_copies"
SCREEN_CELLS = set_speed.SCREEN_CELLS
MARGIN_M = 0.005  # the set search's margin
CANDIDATES = {"copies2": SetConfig(), "copies4": SetConfig(copies=4),
              "copies8": SetConfig(copies=8)}


def cells(out: Path = OUT) -> dict:
    """``{label: {(scene, seed): record}}``: this screening's files and, as ``copies2``, the
    speed screening's ``control`` (the same config)."""
    return set_speed.with_control(out, "copies2")


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, log=print) -> dict:
    return set_speed.control_or_fit(scene, seed, label, "copies2", out, CANDIDATES, log)


def choose(out: Path = OUT, cells_=SCREEN_CELLS) -> dict:
    """The rule: the candidate of the lowest mean val ADE + FDE (x1) over ``cells_`` is chosen
    if it is at least ``MARGIN_M`` below ``copies2``'s; else ``copies2`` stays."""
    return set_speed.margin_choose(cells(out), "copies2", cells_, MARGIN_M)


def screen_table(out: Path = OUT) -> str:
    return set_speed.screen_table(out, chooser=choose, cells=cells(out))


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
