"""Issue 49, a direction: more rotated and mirrored training copies for the set head
(``SetConfig.copies``; the search covered 1 and 2 only, for its cost), screened on validation
(docs/decisions.md, "More training copies for the set").

The cells and the fit are ``kagt_repro.set_speed``'s (``screen_cell``: the head fitted on
the frozen committed KAGT rb run, val stress test, test numbers shown, never used);
``copies2``, today's head, is that screening's ``control`` (the same ``SetConfig()``, whose
fit has not changed since: its files are read from ``results/set_speed``).
"""

from __future__ import annotations

import json
from pathlib import Path

from kagt_jax.config import REPO_ROOT
from kagt_jax.model.sample_set import SetConfig
from kagt_repro import set_speed

OUT = REPO_ROOT / "results" / "set_copies"
SCREEN_CELLS = set_speed.SCREEN_CELLS
MARGIN_M = 0.005  # the set search's margin
CANDIDATES = {"copies2": SetConfig(), "copies4": SetConfig(copies=4),
              "copies8": SetConfig(copies=8)}


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, log=print) -> dict:
    out = Path(out)
    if label == "copies2":  # the speed screening's control: the same config, read
        src = set_speed.OUT / f"{scene}-s{seed}-control.json"
        dst = out / f"{scene}-s{seed}-copies2.json"
        if not dst.is_file():
            out.mkdir(parents=True, exist_ok=True)
            rec = json.loads(src.read_text())
            dst.write_text(json.dumps({**rec, "label": "copies2",
                                       "from": str(src.relative_to(REPO_ROOT))}, indent=1)
                           + "\n")
        return json.loads(dst.read_text())
    return set_speed.screen_cell(scene, seed, label, out=out, log=log,
                                 set_cfg=CANDIDATES[label])


def choose(out: Path = OUT, cells=SCREEN_CELLS) -> dict:
    """The rule: the candidate of the lowest mean val ADE + FDE (x1) over ``cells`` is chosen
    if it is at least ``MARGIN_M`` below ``copies2``'s; else ``copies2`` stays."""
    got = {lab: rs for lab, rs in set_speed._cells(out).items() if all(c in rs for c in cells)}
    if "copies2" not in got:
        return {"chosen": None, "complete": sorted(got)}
    x1 = {lab: set_speed._mean(rs, cells, "1") for lab, rs in got.items()}
    x2 = {lab: set_speed._mean(rs, cells, "2") for lab, rs in got.items()}
    best = min(x1, key=x1.get)
    ok = best != "copies2" and x1[best] <= x1["copies2"] - MARGIN_M
    return {"x1": x1, "x2": x2, "best": best, "chosen": best if ok else "copies2",
            "complete": sorted(got)}


def screen_table(out: Path = OUT) -> str:
    return set_speed.screen_table(out, chooser=choose)


__all__ = ["CANDIDATES", "OUT", "choose", "screen_cell", "screen_table"]
