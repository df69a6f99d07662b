#!/usr/bin/env python
"""Screen the KAGT readings (issue 18): train the candidates, show their status.

    python bin/screen.py --train [--workers 2] [--tags ra,rb]   # resumable, exports each run
    python bin/screen.py --status
    python bin/screen.py --report                               # docs/screening.md

Each candidate (kagt_jax.screening.CANDIDATES) is ST-Graph at alpha 0.3 on eth, hotel and
zara1 with seeds 0, 1, 2; finished runs land in results/runs/<name>-<tag>/ (commit them).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--tags", default=None, help="candidates (default: all)")
    p.add_argument("--scenes", default="eth,hotel,zara1")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--runs-root", default="runs/screen")
    p.add_argument("--results", default="results/runs")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--train", action="store_true")
    g.add_argument("--status", action="store_true")
    g.add_argument("--report", action="store_true",
                   help="render docs/screening.md from the committed runs (and print it)")
    a = p.parse_args(argv)
    from kagt_jax.runtime import configure

    configure()
    from kagt_jax.screening import CANDIDATES, screen_specs
    from kagt_jax.study import best_vals, run_queue, status, status_table

    tags = a.tags.split(",") if a.tags else list(CANDIDATES)
    unknown = [t for t in tags if t not in CANDIDATES]
    if unknown:
        print(f"error: unknown candidate(s) {unknown}; known: {list(CANDIDATES)}",
              file=sys.stderr)
        return 2
    if a.report:
        return report(["study", *tags], a.results)
    specs = screen_specs(tags, a.scenes.split(","))
    if a.status:
        st = status(specs, a.runs_root, a.results)
        print(status_table(st, {**best_vals(specs, a.results), **best_vals(specs, a.runs_root)}))
        print(f"{sum(v == 'done' for v in st.values())} of {len(st)} done")
        return 0
    st = run_queue(specs, a.runs_root, a.results, a.workers, log=lambda m: print(m, flush=True))
    print(status_table(st, {**best_vals(specs, a.results), **best_vals(specs, a.runs_root)}))
    return 0 if all(v == "done" for v in st.values()) else 1


def report(tags, results_root) -> int:
    import json

    from kagt_jax.config import REPO_ROOT
    from kagt_jax.screening import choose, screening_markdown, screening_rows

    cache_file = REPO_ROOT / "results" / "screening" / "health.json"
    cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    n = len(cache)
    rows = screening_rows(results_root, tags, cache)
    if len(cache) != n:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        cache_file.write_text(json.dumps(cache, indent=1, sort_keys=True) + "\n")
    md = screening_markdown(rows, choose(rows))
    (REPO_ROOT / "docs" / "screening.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    from kagt_jax.cli import run_cli

    sys.exit(run_cli(main))
