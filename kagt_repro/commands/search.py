"""A Ray Tune search of the learned sample set's settings on validation (issue 49, item 2;
``kagt_repro.set_search``; docs/decisions.md, "The set head's search").

    python bin/search.py --samples 24                  # local Ray, one trial per core
    python bin/search.py --samples 24 --address HOST:6379   # a running Ray cluster
    python bin/search.py --report                      # the committed trials as a table
    python bin/search.py --refit --seed 0              # the choice on the five test scenes

The experiment lives in --storage (default runs/tune); the same command again resumes it.
Once it ends, results/set_search/trials.json and chosen.json are written: commit them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from kagt_jax.config import SCENES


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--samples", type=int, default=24, help="trials drawn (default 24)")
    p.add_argument("--name", default="set_search", help="the experiment's name")
    p.add_argument("--storage", default=None, help="where Tune keeps it (default runs/tune)")
    p.add_argument("--address", default=None, help="a Ray cluster's address (default: local)")
    p.add_argument("--cpus", type=int, default=None, help="local Ray: trials at once")
    p.add_argument("--grace", type=int, default=5, help="ASHA: epochs before a first stop")
    p.add_argument("--report", action="store_true", help="print the committed trials table")
    p.add_argument("--refit", action="store_true",
                   help="fit the chosen point and today's config on every scene's KAGT rb run "
                        "(--seed) and score them on the test splits (results/set_search/"
                        "refit/<scene>-s<seed>.json; resumable)")
    p.add_argument("--seed", type=int, default=0, help="with --refit: the runs' seed")
    p.add_argument("--scenes", default=",".join(SCENES),
                   help="with --refit: a comma list (two processes may split them)")
    a = p.parse_args(argv)
    from kagt_repro import set_search as ss

    if a.report:
        rows = json.loads((ss.OUT / "trials.json").read_text())
        print(ss.render(rows, top=len(rows)))
        if (ss.OUT / ss.REFIT).is_dir():
            print("\nRefitted on the five scenes, test splits (best of 20, m):\n")
            print(ss.refit_table())
        return 0
    if a.refit:
        chosen = json.loads((ss.OUT / "chosen.json").read_text())
        points = {"today's config": ss.default_point()}
        if not chosen["kept_default"]:
            points = {"chosen": chosen["config"], **points}
        ss.refit(points, a.seed, a.scenes.split(","), log=lambda m: print(m, flush=True))
        return 0
    try:
        import ray.tune  # noqa: F401
    except ImportError:
        print("error: the search needs Ray Tune: pip install -e '.[cluster]'", file=sys.stderr)
        return 2
    from kagt_jax.provenance import loaded_commit

    t0 = time.time()
    grid = ss.search(a.name, a.samples, a.storage, a.address, a.cpus, a.grace,
                     log=lambda m: print(m, flush=True))
    rows = ss.trials_table(grid)
    meta = {"command": "python bin/search.py " + " ".join(argv or sys.argv[1:]),
            "samples": a.samples, "grace": a.grace, "cells": [list(c) for c in ss.SEARCH_CELLS],
            "objective": "mean over the cells of val best-of-20 ADE + FDE, best epoch",
            "commit": loaded_commit(), "wall_s": round(time.time() - t0, 1)}
    out = ss.write_results(rows, meta=meta)
    print(ss.render(rows))
    print(f"trials and the chosen point in {out}")
    return 0


def cli() -> int:
    return main()
