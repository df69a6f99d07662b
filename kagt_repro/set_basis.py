"""Issue 49, a direction: anchors and a low-rank trajectory basis for the set head
(``SetConfig.anchors``, ``SetConfig.basis``; EigenTrajectory's ideas, our own code), screened
on validation (docs/decisions.md, "Anchors and a trajectory basis for the set").

The cells and the fit are ``kagt_repro.set_speed``'s (``screen_cell``: the head fitted on
the frozen committed KAGT rb run, val stress test, test numbers shown, never used);
``control``, today's head, is the speed screening's ``control`` (the same ``SetConfig()``,
whose fit has not changed since: read from ``results/set_speed``, not fitted again).
"""

from __future__ import annotations

from pathlib import Path

from kagt_jax.config import REPO_ROOT
from kagt_jax.model.sample_set import SetConfig
from kagt_repro import set_speed

OUT = REPO_ROOT / "results" / "set_basis"
SCREEN_CELLS = set_speed.SCREEN_CELLS
MARGIN_M = 0.005  # the set search's margin
CANDIDATES = {"control": SetConfig(), "anchors": SetConfig(anchors=True),
              "basis6": SetConfig(basis=6), "basis6_anchors": SetConfig(basis=6, anchors=True),
              "basis4_anchors": SetConfig(basis=4, anchors=True),
              "basis10_anchors": SetConfig(basis=10, anchors=True)}


def cells(out: Path = OUT) -> dict:
    """``{label: {(scene, seed): record}}``: this screening's files and, as ``control``, the
    speed screening's ``control`` (the same config)."""
    return {"control": set_speed._cells(set_speed.OUT)["control"], **set_speed._cells(out)}


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, log=print) -> dict:
    if label == "control":  # the speed screening's control: read, not fitted again
        return cells(out)["control"][(scene, seed)]
    return set_speed.screen_cell(scene, seed, label, out=out, log=log,
                                 set_cfg=CANDIDATES[label])


def choose(out: Path = OUT, cells_=SCREEN_CELLS) -> dict:
    """The rule: the candidate of the lowest mean val ADE + FDE (x1) over ``cells_`` is chosen
    if it is at least ``MARGIN_M`` below ``control``'s; else ``control`` stays."""
    got = {lab: rs for lab, rs in cells(out).items() if all(c in rs for c in cells_)}
    x1 = {lab: set_speed._mean(rs, cells_, "1") for lab, rs in got.items()}
    x2 = {lab: set_speed._mean(rs, cells_, "2") for lab, rs in got.items()}
    best = min(x1, key=x1.get)
    ok = best != "control" and x1[best] <= x1["control"] - MARGIN_M
    return {"x1": x1, "x2": x2, "best": best, "chosen": best if ok else "control",
            "complete": sorted(got)}


def screen_table(out: Path = OUT) -> str:
    return set_speed.screen_table(out, chooser=choose, cells=cells(out))


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
