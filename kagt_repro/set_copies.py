"""Issue 49, a direction: more rotated and mirrored training copies for the set head
(``SetConfig.copies``; the search covered 1 and 2 only, for its cost), screened on validation
(docs/decisions.md, "More training copies for the set").

The cells and the fit are ``kagt_repro.set_speed``'s (``screen_cell``: the head fitted on
the frozen committed KAGT rb run, val stress test, test numbers shown, never used);
``copies2``, today's head, is that screening's ``control`` (the same ``SetConfig()``, whose
fit has not changed since: read from ``results/set_speed``, not copied).
"""

from __future__ import annotations

from kagt_jax.config import REPO_ROOT
from kagt_jax.model.sample_set import SetConfig
from kagt_repro import set_speed

OUT = REPO_ROOT / "results" / "set_copies"
SCREEN_CELLS = set_speed.SCREEN_CELLS
MARGIN_M = 0.005  # the set search's margin
CANDIDATES = {"copies2": SetConfig(), "copies4": SetConfig(copies=4),
              "copies8": SetConfig(copies=8)}


# the speed screening's ``copies2`` is this one's ``copies2`` (the same config); the rule: the
# candidate of the lowest mean val ADE + FDE (x1) over the cells is chosen if it is at least
# ``MARGIN_M`` below ``copies2``'s, else ``copies2`` stays
SCREENING = set_speed.MarginScreening(OUT, "copies2", CANDIDATES, MARGIN_M)
cells, screen_cell = SCREENING.cells, SCREENING.screen_cell
choose, screen_table = SCREENING.choose, SCREENING.screen_table


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
