"""Screen the KAGT readings (issue 18): train the candidates, show their status.

    python bin/screen.py --train [--workers 2] [--tags ra,rb]   # resumable, exports each run
    python bin/screen.py --status
    python bin/screen.py --train --tags rbaug                   # a screened option
    python bin/screen.py --report                               # docs/screening.md

Each candidate (kagt_repro.screening.CANDIDATES) is ST-Graph at alpha 0.3 on eth, hotel
and zara1 with seeds 0, 1, 2; finished runs land in results/runs/<name>-<tag>/ (commit them).
Screened options (OPTIONS: beyond the paper) are trained and reported the same way and never
chosen.
"""

from __future__ import annotations

import argparse
import sys

from kagt_jax.commands.options import add_backend, backend_kw, ints


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--tags", default=None,
                   help="candidates or options (default: the candidates; with --report, all)")
    p.add_argument("--scenes", default="eth,hotel,zara1")
    p.add_argument("--seeds", default=None, type=ints, help="comma list (default 0,1,2)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--runs-root", default="runs/screen")
    p.add_argument("--results", default="results/runs")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--train", action="store_true")
    g.add_argument("--status", action="store_true")
    g.add_argument("--report", action="store_true",
                   help="render docs/screening.md from the committed runs (and print it)")
    add_backend(p)
    a = p.parse_args(argv)
    from kagt_jax.runtime import configure

    configure()
    from kagt_repro.results import run_study
    from kagt_repro.screening import CANDIDATES, SCREEN_SEEDS, SCREENED, screen_specs

    # --train/--status default to the candidates; --report shows the options beside them
    tags = a.tags.split(",") if a.tags else list(SCREENED if a.report else CANDIDATES)
    unknown = [t for t in tags if t not in SCREENED]
    if unknown:
        print(f"error: unknown candidate(s) {unknown}; known: {list(SCREENED)}",
              file=sys.stderr)
        return 2
    if a.report:
        return report(["study", *tags], a.results)
    specs = screen_specs(tags, a.scenes.split(","), a.seeds or SCREEN_SEEDS)
    try:
        kw = backend_kw(a)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    done = run_study(specs, a.runs_root, a.results, a.workers, status_only=a.status,
                     log=lambda m: print(m, flush=True), **kw)
    return 0 if a.status or done else 1


def report(tags, results_root) -> int:
    from kagt_repro.screening import render_report

    print(render_report(tags, results_root))
    return 0


def cli() -> int:
    """The ``kagt-screen`` entry point (and ``bin/screen.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
