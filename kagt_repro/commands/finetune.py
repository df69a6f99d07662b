"""The KAGT encoder fine-tuned end to end with its learned set, screened on validation
(issue 49; ``kagt_repro.finetune``; docs/decisions.md, "The encoder fine-tuned with the set").

    python bin/finetune.py --labels control,ft1e-4 --cells eth:0,hotel:0   # run cells
    python bin/finetune.py --report                                      # the table, the rule

Each (cell, candidate) writes results/finetune/screen/<scene>-s<seed>-<label>.json as it
ends; a rerun skips what is there (two processes may take different cells).
"""

from __future__ import annotations

import argparse


def main(argv=None) -> int:
    from kagt_repro import finetune as F

    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--labels", default=",".join(F.CANDIDATES),
                   help=f"candidates, a comma list of {', '.join(F.CANDIDATES)}")
    p.add_argument("--cells", default=",".join(f"{s}:{d}" for s, d in F.SCREEN_CELLS),
                   help="SCENE:SEED, a comma list (default: the screening cells)")
    p.add_argument("--weights", action="store_true",
                   help="also keep each fine-tuned pair (results/finetune/runs/)")
    p.add_argument("--report", action="store_true", help="print the table and the rule's choice")
    a = p.parse_args(argv)
    if a.report:
        print(F.screen_table())
        return 0
    labels = [x for x in a.labels.split(",") if x]
    unknown = sorted(set(labels) - set(F.CANDIDATES))
    if unknown:
        p.error(f"unknown candidates {unknown} (known: {', '.join(F.CANDIDATES)})")
    for cell in a.cells.split(","):
        scene, _, seed = cell.partition(":")
        for lab in labels:
            F.screen_cell(scene, int(seed or 0), lab, weights=a.weights,
                          log=lambda m: print(m, flush=True))
    print(F.screen_table())
    return 0


def cli() -> int:
    return main()
