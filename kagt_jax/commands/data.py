"""Look at trajectory data before using it.

    python bin/data.py report PATH [PATH ...] [--json out.json]
    python bin/data.py scenes [--data-root DIR]
    python bin/data.py to-ndjson FILE OUT.ndjson

``report``: per file, rows, tracks, frame ids and the steps between them, tracks kept and
dropped with the reason (short: fewer frames than a window; gaps: no 20 consecutive frame ids;
alone: never with another pedestrian), windows and pedestrian-windows, and warnings (mixed
frame steps, interleaved frame ids, many tracks lost). PATH: a file, a folder of files, a
scene folder (one report per split) or a data root (per scene and split).
``scenes``: the scenes of a data root and the splits each has.
``to-ndjson``: a text file's 20-frame windows as a TrajNet++ file (one scene per window, its
first pedestrian by id the primary); reading it back gives the same windows.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from kagt_jax.commands.options import add_conversion, conversion


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("report", help="the data report of files, folders, scenes or roots")
    r.add_argument("paths", nargs="+", metavar="PATH")
    r.add_argument("--json", default=None, metavar="PATH", help="also write the reports here")
    add_conversion(r)
    s = sub.add_parser("scenes", help="the scenes of a data root")
    s.add_argument("--data-root", default=None)
    c = sub.add_parser("to-ndjson", help="a text file's windows as a TrajNet++ .ndjson file")
    c.add_argument("src", metavar="FILE")
    c.add_argument("out", metavar="OUT")
    c.add_argument("--fps", type=float, default=2.5, help="the scenes' fps field (default 2.5)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    from kagt_jax.data import DataError

    try:
        if a.cmd == "scenes":
            from kagt_jax.data import SPLITS, resolve_data_root, scene_names

            root = resolve_data_root(a.data_root)
            print(f"data root {root}")
            for sc in scene_names(root):
                print(f"  {sc:<16} " + " ".join(s for s in SPLITS if (root / sc / s).is_dir()))
            return 0
        if a.cmd == "to-ndjson":
            from kagt_jax.data.trajnet import text_to_ndjson

            n = text_to_ndjson(a.src, a.out, fps=a.fps)
            print(f"wrote {a.out}: {n} scene(s)")
            return 0
        from kagt_jax.config import DataConfig
        from kagt_jax.data.report import format_report, report_paths

        reports = report_paths(a.paths, DataConfig(**conversion(a)))
    except DataError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("\n\n".join(format_report(r) for r in reports))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(reports, indent=1))
    return 0



def cli() -> int:
    """The ``kagt-data`` entry point (and ``bin/data.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
