"""Table 3 (alpha 0.1, 0.5, 0) in the chosen reading, trained by the code of 5507ed6, the
commit Tables 1 and 4 in that reading were trained at (issue 18: all runs of the new
tables from one commit). 5507ed6's ``bin/study.py --chosen`` has no ``--tables``, but its
``study_specs`` takes the reading and the tag, so this script calls it from a worktree at
that commit. From the main checkout (docs/decisions.md, "Table 3 at the same commit"):

    git worktree add --detach ../tables 5507ed6            # once
    mkdir -p ../tables/runs/tables && cp -r results/partial/tables/* ../tables/runs/tables/
    cd ../tables && PYTHONPATH=$PWD python "$OLDPWD/scripts/table3_rb.py" \
        --results "$OLDPWD/results/runs"                  # --list: the 45 names only

``PYTHONPATH=$PWD`` makes the worktree's code the one imported (the editable install points
at the main checkout). Finished runs are exported into ``--results``; committed ones are
skipped, partial ones resume from their last checkpoint.
"""

import argparse
import sys

from kagt_jax.runtime import configure

configure()
from kagt_repro.paper import CHOSEN, CHOSEN_TAG, study_specs  # noqa: E402
from kagt_repro.results import run_study  # noqa: E402

CONFIGS = ("st_graph-a0.1", "st_graph-a0.5", "st_graph-a0")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", required=True, help="the main checkout's results/runs")
    ap.add_argument("--runs-root", default="runs/tables")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--list", action="store_true", help="print the run names and stop")
    a = ap.parse_args(argv)
    specs = study_specs((3,), (0, 1, 2), configs=CONFIGS, reading=CHOSEN, tag=CHOSEN_TAG)
    if a.list:
        print("\n".join(s.name for s in specs))
        return 0
    run_study(specs, a.runs_root, a.results, workers=a.workers)
    return 0


if __name__ == "__main__":
    sys.exit(main())
