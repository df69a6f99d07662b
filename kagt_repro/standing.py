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
# The served kagt_plus (one seed a scene) with the benchmark's windows and with windows of
# one pedestrian too (``bin/eval.py --weights kagt_plus --no-baselines --scene all
# --min-peds 1``; the other file: the same command without ``--min-peds``).
WINDOWS = {"2": REPO_ROOT / "results" / "field" / "served_min_peds2.json",
           "1": REPO_ROOT / "results" / "field" / "served_min_peds1.json"}


def ours(root: Path, where: str = "set", keys=("ade", "fde")) -> tuple[list[int], dict] | None:
    """``(seeds, {scene: (ade, fde)})``: kagt_plus's per-scene means over the seeds (of
    ``final.FINAL_SEEDS``) whose sets cover every scene; None when no seed does. ``where``,
    ``keys``: ``("paired", ("joint_ade", "joint_fde"))`` for the joint best of 20 of the
    samples paired as served."""
    per = {sd: {sc: final._numbers("rb", where, sc, sd, root) for sc in SCENES}
           for sd in final.FINAL_SEEDS}
    seeds = [sd for sd, v in per.items() if all(x is not None for x in v.values())]
    if not seeds:
        return None
    return seeds, {sc: tuple(float(np.mean([per[s][sc][k] for s in seeds]))
                             for k in keys) for sc in SCENES}


def served(path: Path) -> dict | None:
    """``{scene: (ade, fde, n_peds)}`` of kagt_plus in a ``bin/eval.py --json`` file."""
    if not Path(path).is_file():
        return None
    m = json.loads(Path(path).read_text())["models"]["kagt_plus"]["scenes"]
    return {sc: (m[sc]["ade"], m[sc]["fde"], int(m[sc]["n_peds"])) for sc in SCENES}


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
    return lines + variants(root)


def variants(root: Path) -> list[str]:
    """The two protocol variants users ask about: the joint (scene-level) best of 20, and
    windows that need one pedestrian rather than two (the served models)."""
    cell = lambda a, f: f"{a:.3f} / {f:.3f}"
    rows = []
    joint = ours(root, "paired", ("joint_ade", "joint_fde"))
    if joint is not None:
        seeds, j = joint
        rows.append(f"| kagt_plus, joint best of 20 (seeds {', '.join(map(str, seeds))}) | "
                    + " | ".join(cell(*j[s]) for s in SCENES) + " | "
                    + cell(np.mean([j[s][0] for s in SCENES]), np.mean([j[s][1] for s in SCENES]))
                    + " |")
    for n, label in (("2", "windows of 2 or more pedestrians (the benchmark's)"),
                     ("1", "windows of 1 or more")):
        got = served(WINDOWS[n])
        if got is not None:
            rows.append(f"| kagt_plus served, {label} | " + " | ".join(
                f"{cell(a, f)} ({k})" for a, f, k in (got[s] for s in SCENES)) + " | "
                + cell(np.mean([got[s][0] for s in SCENES]), np.mean([got[s][1] for s in SCENES]))
                + " |")
    if not rows:
        return []
    return ["Under the protocol's variants (ADE / FDE in m; the served rows are the models "
            "`--weights kagt_plus` serves, one seed a scene, with the pedestrians scored in "
            "brackets; `bin/eval.py --weights kagt_plus --no-baselines --scene all "
            "[--min-peds 1]`):", "",
            "| ours | " + " | ".join(s.upper() for s in SCENES) + " | AVG |",
            "|---|" + "---|" * (len(SCENES) + 1), *rows, ""]
