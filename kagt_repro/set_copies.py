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
    """``{label: {(scene, seed): record}}``: this screening's files and, as ``copies2`` unless
    ``out`` has its own, the speed screening's ``control`` (the same config)."""
    return {"copies2": set_speed._cells(set_speed.OUT)["control"], **set_speed._cells(out)}


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, log=print) -> dict:
    if label == "copies2":  # the speed screening's control: read, not fitted again
        return cells(out)["copies2"][(scene, seed)]
    return set_speed.screen_cell(scene, seed, label, out=out, log=log,
                                 set_cfg=CANDIDATES[label])


def choose(out: Path = OUT, cells_=SCREEN_CELLS) -> dict:
    """The rule: the candidate of the lowest mean val ADE + FDE (x1) over ``cells_`` is chosen
    if it is at least ``MARGIN_M`` below ``copies2``'s; else ``copies2`` stays."""
    got = {lab: rs for lab, rs in cells(out).items() if all(c in rs for c in cells_)}
    x1 = {lab: set_speed._mean(rs, cells_, "1") for lab, rs in got.items()}
    x2 = {lab: set_speed._mean(rs, cells_, "2") for lab, rs in got.items()}
    best = min(x1, key=x1.get)
    ok = best != "copies2" and x1[best] <= x1["copies2"] - MARGIN_M
    return {"x1": x1, "x2": x2, "best": best, "chosen": best if ok else "copies2",
            "complete": sorted(got)}


def screen_table(out: Path = OUT) -> str:
    return set_speed.screen_table(out, chooser=choose, cells=cells(out))


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
