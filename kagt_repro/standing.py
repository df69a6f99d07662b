"""Where kagt_plus stands in the field (issue 49): the published ETH/UCY numbers beside
ours, per scene, best of 20 (the last section of docs/forecaster.md).

Published rows: ``results/field/published.json``, each method's self-reported ADE / FDE per
scene (numbers from the papers, not rerun here; a note where its protocol differs from ours);
their AVG is the mean of the five scenes. Ours: the learned sets of kagt_plus
(``sample_set.json`` test numbers of the KAGT rb runs), per scene the mean over the seeds that
have a set on all five scenes, chosen and fitted on validation only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT, SCENES
from kagt_repro import final

PUBLISHED = REPO_ROOT / "results" / "field" / "published.json"


def ours(root: Path) -> tuple[list[int], dict] | None:
    """``(seeds, {scene: (ade, fde)})``: kagt_plus's per-scene means over the seeds (of
    ``final.FINAL_SEEDS``) whose sets cover every scene; None when no seed does."""
    per = {sd: {sc: final._numbers("rb", "set", sc, sd, root) for sc in SCENES}
           for sd in final.FINAL_SEEDS}
    seeds = [sd for sd, v in per.items() if all(x is not None for x in v.values())]
    if not seeds:
        return None
    return seeds, {sc: tuple(float(np.mean([per[s][sc][k] for s in seeds]))
                             for k in ("ade", "fde")) for sc in SCENES}


def section(root: Path, published: Path = PUBLISHED) -> list[str]:
    """Markdown lines: the field's table with kagt_plus's row, and the gaps to the best."""
    mine = ours(root)
    if mine is None or not Path(published).is_file():
        return []
    pub = json.loads(Path(published).read_text())
    if pub["scenes"] != list(SCENES):
        raise ValueError(f"{published}: scenes {pub['scenes']} are not {list(SCENES)}")
    seeds, o = mine
    cell = lambda a, f: f"{a:.2f} / {f:.2f}"
    lines = ["## Against the field (issue 49)", "",
             "Best of 20 per agent, ADE / FDE in m, leave one scene out, 8 / 12 steps. The "
             "published rows are self-reported (`results/field/published.json`, not rerun "
             "here); AVG is the mean of the five scenes. kagt_plus: mean over seeds "
             f"{', '.join(map(str, seeds))}, every choice made on validation.", "",
             "| method | " + " | ".join(s.upper() for s in SCENES) + " | AVG | note |",
             "|---|" + "---|" * (len(SCENES) + 2)]
    best_a, best_f = {}, {}
    for m in pub["methods"]:
        a, f = np.asarray(m["ade"]), np.asarray(m["fde"])
        for i, sc in enumerate(SCENES):
            best_a[sc] = min(best_a.get(sc, np.inf), a[i])
            best_f[sc] = min(best_f.get(sc, np.inf), f[i])
        best_a["avg"] = min(best_a.get("avg", np.inf), a.mean())
        best_f["avg"] = min(best_f.get("avg", np.inf), f.mean())
        lines.append(f"| {m['method']} ({m['year']}) | "
                     + " | ".join(cell(a[i], f[i]) for i in range(len(SCENES)))
                     + f" | {cell(a.mean(), f.mean())} | {m['note']} |")
    oa = float(np.mean([o[s][0] for s in SCENES]))
    of = float(np.mean([o[s][1] for s in SCENES]))
    lines.append("| **kagt_plus (here)** | " + " | ".join(cell(*o[s]) for s in SCENES)
                 + f" | **{cell(oa, of)}** | val-only selection |")
    gaps = [f"{s.upper()} {o[s][0] - best_a[s]:+.2f} / {o[s][1] - best_f[s]:+.2f}"
            for s in SCENES]
    lines += ["", "kagt_plus minus the best published number of each column (m, ADE / FDE; "
              "negative: ahead): " + ", ".join(gaps)
              + f", AVG {oa - best_a['avg']:+.3f} / {of - best_f['avg']:+.3f}.", ""]
    return lines
