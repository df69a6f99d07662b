"""Issue 49, a direction: anchors and a low-rank trajectory basis for the set head
(``SetConfig.anchors``, ``SetConfig.basis``; EigenTrajectory's ideas, our own code), screened
on validation (docs/decisions.md, "Anchors and a trajectory basis for the set").

The cells and the fit are ``kagt_repro.set_speed``'s (``screen_cell``: the head fitted on
the frozen committed KAGT rb run, val stress test, test numbers shown, never used);
``control``, today's head, is the speed screening's ``control`` (the same ``SetConfig()``,
whose fit has not changed since: read from ``results/set_speed``, not fitted again).
"""

from __future__ import annotations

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


# the speed screening's ``control`` is this one's ``control`` (the same config); the rule: the
# candidate of the lowest mean val ADE + FDE (x1) over the cells is chosen if it is at least
# ``MARGIN_M`` below ``control``'s, else ``control`` stays
SCREENING = set_speed.MarginScreening(OUT, "control", CANDIDATES, MARGIN_M)
cells, screen_cell = SCREENING.cells, SCREENING.screen_cell
choose, screen_table = SCREENING.choose, SCREENING.screen_table


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
