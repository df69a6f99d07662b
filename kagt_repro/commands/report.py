"""Write docs/RESULTS.md (and its figures) from the committed results; no training.

    python bin/report.py [--results results] [--out docs/RESULTS.md] [--no-figures]
    python bin/report.py --check      # exit 1 when docs/RESULTS.md, the README's results
                                      # table and claims or the guide's claims block is not
                                      # the fresh render

The markdown is a pure function of ``results/runs/*`` and ``results/baselines/*``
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
    p.add_argument("--guide", default="docs/guide.md",
                   help="the guide whose claims block is rewritten (and checked)")
    p.add_argument("--forecaster", default="docs/forecaster.md",
                   help="the forecaster's page (bin/forecast.py --report's render), rewritten "
                        "(and checked) where it exists")
    a = p.parse_args(argv)
    docs = rendered(a.results, a.out, a.readme, a.guide, a.forecaster)
    if a.check:
        stale = [f for f, text in docs.items() if not f.is_file() or f.read_text() != text]
        for f in docs:
            state = f"differs from the render of {a.results}" if f in stale else "up to date"
            print(f"{f}: {state}")
        return 1 if stale else 0
    for f, text in docs.items():
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)
        print(f"wrote {f}")
    if not a.no_figures:
        from kagt_repro.aggregate import load
        from kagt_repro.figures import figures  # matplotlib: only to write the PNGs

        for f in figures(load(a.results), Path(a.out).parent / "figures"):
            print(f"wrote {f}")
    return 0


def rendered(results="results", out="docs/RESULTS.md", readme="README.md",
             guide="docs/guide.md", forecaster="docs/forecaster.md") -> dict:
    """``{path: text}``: docs/RESULTS.md, and the README (its results table and claims
    block), the guide (its claims block) and docs/forecaster.md where those files exist,
    rendered from ``results``: what ``bin/report.py`` writes and ``--check`` compares."""
    from kagt_repro import final
    from kagt_repro.aggregate import load
    from kagt_repro.front import (
        CLAIMS_BEGIN,
        CLAIMS_END,
        claims_block,
        forecaster_doc,
        readme_table,
        replace_block,
        results_lead,
    )
    from kagt_repro.report import render

    data = load(results)
    runs = Path(results) / "runs"
    # judged once for every page: the forecaster page's claims (with those against sampled CV
    # and the CV fan) where it exists, the other pages' read from those rows
    every = final.claims(runs) if Path(forecaster).is_file() else None
    rows = final.read_claims(every) if every else final.claims(runs, with_scv=False)
    docs = {Path(out): render(data, lead=results_lead(results, rows))}
    claims = claims_block(results, rows)
    readme, guide = Path(readme), Path(guide)
    if readme.is_file():
        text = replace_block(readme.read_text(), readme_table(data, results))
        docs[readme] = replace_block(text, claims, CLAIMS_BEGIN, CLAIMS_END, str(readme))
    if guide.is_file():
        docs[guide] = replace_block(guide.read_text(), claims, CLAIMS_BEGIN, CLAIMS_END,
                                    str(guide))
    if Path(forecaster).is_file():
        docs[Path(forecaster)] = forecaster_doc(results, every)
    return docs


def cli() -> int:
    """The ``kagt-report`` entry point (and ``bin/report.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
