"""The KAGT encoder fine-tuned end to end with its learned set, screened on validation
(issue 49; ``kagt_repro.finetune``; docs/decisions.md, "The encoder fine-tuned with the set").

    python bin/finetune.py --labels control,ft1e-4 --cells eth:0,hotel:0   # run cells
    python bin/finetune.py --report                                      # the table, the rule
    python bin/finetune.py --screen speed --labels control,sn            # the speed heads

--screen social: the social set decoder (``kagt_repro.set_social``); with --refit, the label
refitted on every KAGT rb run of --cells (default: every scene, seeds 0-4) into
results/set_social/refit/, and --report adds its five-seed table and paired claim.
--screen basis: the set head with anchors and a trajectory basis (``kagt_repro.set_basis``).
--screen copies: the set head with 4 or 8 rotated training copies (``kagt_repro.set_copies``).
--screen speed: the set heads that read pedestrians in units of their speed and training
copies sped up (``kagt_repro.set_speed``; results/set_speed/<scene>-s<seed>-<label>.json).

Each (cell, candidate) writes results/finetune/screen/<scene>-s<seed>-<label>.json as it
ends; a rerun skips what is there (two processes may take different cells).
"""

from __future__ import annotations

import argparse


def main(argv=None) -> int:
    from kagt_repro import finetune, set_basis, set_copies, set_social, set_speed

    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--screen", choices=("finetune", "speed", "copies", "basis", "social"),
                   default="finetune",
                   help="which screening (default: the encoder's fine-tune)")
    p.add_argument("--labels", default=None,
                   help=f"candidates, a comma list (default all): finetune: "
                        f"{', '.join(finetune.CANDIDATES)}; speed: "
                        f"{', '.join(set_speed.CANDIDATES)}; copies: "
                        f"{', '.join(set_copies.CANDIDATES)}; basis: "
                        f"{', '.join(set_basis.CANDIDATES)}; social: "
                        f"{', '.join(set_social.CANDIDATES)}")
    p.add_argument("--cells", default=None,
                   help="SCENE:SEED, a comma list (default: the screening cells; with --refit "
                        "every scene, seeds 0-4)")
    p.add_argument("--weights", action="store_true",
                   help="also keep each fine-tuned pair (results/finetune/runs/)")
    p.add_argument("--report", action="store_true", help="print the table and the rule's choice")
    p.add_argument("--refit", action="store_true",
                   help="--screen social: refit one label on every scene, seeds 0-4")
    a = p.parse_args(argv)
    F = {"finetune": finetune, "speed": set_speed, "copies": set_copies,
         "basis": set_basis, "social": set_social}[a.screen]
    if a.report:
        print(F.screen_table())
        if F is set_speed and set_speed.REFIT.is_dir():
            print("\nThe chosen head refitted on every scene, seeds 0-4 (test, best of 20):\n")
            print(set_speed.refit_table())
            _print_claims(set_speed.claims())
        if F is set_social and set_social.REFIT.is_dir():
            print("\nThe social decoder refitted on every scene:\n")
            print(set_social.refit_table())
            _print_claims(set_social.refit_claims())
        return 0
    if a.refit:
        if F is not set_social:
            p.error("--refit is for --screen social")
        label = (a.labels or "social1").split(",")[0]
        if label not in set_social.CANDIDATES:
            p.error(f"unknown candidate {label!r} (known: {', '.join(set_social.CANDIDATES)})")
        cells = a.cells or ",".join(f"{sc}:{sd}" for sd in set_social.REFIT_SEEDS
                                    for sc in ("eth", "hotel", "univ", "zara1", "zara2"))
        for cell in cells.split(","):
            scene, _, seed = cell.partition(":")
            set_social.refit_cell(scene, int(seed or 0), label,
                                  log=lambda m: print(m, flush=True))
        print(set_social.refit_table())
        return 0
    labels = [x for x in (a.labels or ",".join(F.CANDIDATES)).split(",") if x]
    unknown = sorted(set(labels) - set(F.CANDIDATES))
    if unknown:
        p.error(f"unknown candidates {unknown} (known: {', '.join(F.CANDIDATES)})")
    cells = a.cells or ",".join(f"{s}:{d}" for s, d in finetune.SCREEN_CELLS)
    for cell in cells.split(","):
        scene, _, seed = cell.partition(":")
        for lab in labels:
            kw = {"weights": a.weights} if F is finetune else {}
            F.screen_cell(scene, int(seed or 0), lab, log=lambda m: print(m, flush=True), **kw)
    print(F.screen_table())
    return 0


def _print_claims(claims) -> None:
    for c in claims:
        print(f"\n{c['claim']}: ADE {c['ade']['diff']:+.4f} [{c['ade']['lo']:+.4f}, "
              f"{c['ade']['hi']:+.4f}], FDE {c['fde']['diff']:+.4f} "
              f"[{c['fde']['lo']:+.4f}, {c['fde']['hi']:+.4f}]: {c['verdict']}")


def cli() -> int:
    return main()
