"""Write docs/RESULTS.md (and its figures) from the committed results; no training.

    python bin/report.py [--results results] [--out docs/RESULTS.md] [--no-figures]
    python bin/report.py --check      # exit 1 when docs/RESULTS.md or the README's results
                                      # table is not the fresh render

The markdown is a pure function of ``results/runs/*`` and ``results/baselines/*.json``
(``kagt_repro.report``): the same results give the same bytes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--results", default="results")
    p.add_argument("--out", default="docs/RESULTS.md")
    p.add_argument("--no-figures", action="store_true", help="skip the PNGs (no matplotlib)")
    p.add_argument("--readme", default="README.md",
                   help="the README whose results table is rewritten (and checked)")
    p.add_argument("--check", action="store_true",
                   help="compare --out with a fresh render instead of writing it")
    a = p.parse_args(argv)
    from kagt_repro.aggregate import load
    from kagt_repro.figures import figures
    from kagt_repro.front import readme_table, replace_block
    from kagt_repro.report import render

    data = load(a.results)
    text = render(data)
    out = Path(a.out)
    readme = Path(a.readme)
    front = replace_block(readme.read_text(), readme_table(data, a.results)) \
        if readme.is_file() else None
    if a.check:
        same = out.is_file() and out.read_text() == text
        print(f"{out}: {'up to date' if same else 'differs from the render of ' + a.results}")
        ok = front is None or front == readme.read_text()
        print(f"{readme}: results table {'up to date' if ok else 'differs from the render'}")
        return 0 if same and ok else 1
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"wrote {out}")
    if front is not None:
        readme.write_text(front)
        print(f"wrote the results table of {readme}")
    if not a.no_figures:
        for f in figures(data, out.parent / "figures"):
            print(f"wrote {f}")
    return 0



def cli() -> int:
    """The ``kagt-report`` entry point (and ``bin/report.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
