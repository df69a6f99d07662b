#!/usr/bin/env python
"""Evaluate released weights, trained runs and baselines on the ETH/UCY test splits.

    python bin/eval.py --weights social-stgcnn --samples 20 --scene all
    python bin/eval.py --run runs/hotel-st_graph-a0.3-s0 --scene hotel --json out.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def parse_args(argv=None):
    from kagt_jax.config import SCENES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--weights", choices=["social-stgcnn", "none"], default=None,
                   help="released weights to evaluate (default: social-stgcnn unless --run)")
    p.add_argument("--weights-dir", default=None,
                   help="folder of social_stgcnn_<scene>.npz (default ../shared/reference/...)")
    p.add_argument("--run", nargs="+", default=[], metavar="DIR",
                   help="trained run folder(s): evaluates each one's best checkpoint")
    p.add_argument("--scene", default="all", help=f"'all' or a comma list of {','.join(SCENES)}")
    p.add_argument("--samples", type=int, default=20, help="K for best-of-K (default 20)")
    p.add_argument("--protocol", choices=["per-agent", "joint", "both"], default="per-agent")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=1,
                   help="average over this many sampling seeds (seed, seed+1, ...)")
    p.add_argument("--no-baselines", action="store_true", help="omit the linear and cv rows")
    p.add_argument("--data-root", default=None)
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results here")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use the persistent compilation cache (kagt_jax.runtime)")
    return p.parse_args(argv)


# Bytes of memory per sample and pedestrian slot in one evaluation batch: an estimate, six
# float32 arrays of 12 x 2 values each (noise, displacements, positions, errors, temporaries).
BYTES_PER_SAMPLE_SLOT = 12 * 2 * 4 * 6


def check_args(args) -> str | None:
    """The flags' ranges, checked before anything runs; a message or None."""
    import os

    if args.samples < 1:
        return f"--samples must be >= 1 (got {args.samples})"
    if args.repeats < 1:
        return f"--repeats must be >= 1 (got {args.repeats})"
    if args.seed < 0:
        return f"--seed must be >= 0 (got {args.seed})"
    if args.weights == "none" and not args.run and args.no_baselines:
        return "nothing to evaluate: --weights none, no --run and --no-baselines"
    if args.json and Path(args.json).is_dir():
        return f"--json {args.json} is a folder; give a file path"
    from kagt_jax.evaluate import EVAL_NODES_PER_BATCH as slots
    need = args.samples * slots * BYTES_PER_SAMPLE_SLOT
    try:
        avail = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        avail = None
    if avail and need > avail // 2:
        return (f"--samples {args.samples} needs about {need / 2**30:.1f} GiB per batch "
                f"({slots} pedestrian slots x {BYTES_PER_SAMPLE_SLOT} bytes per sample), more "
                f"than half of the {avail / 2**30:.1f} GiB free; use fewer samples")
    return None


def main(argv=None) -> int:
    args = parse_args(argv)
    problem = check_args(args)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from kagt_jax.runtime import configure

    configure(cache=not args.no_compile_cache)
    from kagt_jax.config import SCENES, ModelConfig
    from kagt_jax.data import DataError
    from kagt_jax.evaluate import evaluate, format_tables
    from kagt_jax.weights import WeightsError, load_social_stgcnn

    scenes = list(SCENES) if args.scene == "all" else [s.strip() for s in args.scene.split(",")]
    bad = [s for s in scenes if s not in SCENES]
    if bad:
        print(f"error: unknown scene(s) {bad}; expected {','.join(SCENES)} or all",
              file=sys.stderr)
        return 2
    sources: dict = {}
    weights = args.weights or ("none" if args.run else "social-stgcnn")
    if weights == "social-stgcnn":
        base = ModelConfig(variant="base", reshape="reference")
        sources["social-stgcnn"] = lambda s: (base, load_social_stgcnn(s, args.weights_dir))
    if args.run:
        from kagt_jax.checkpoint import run_sources

        try:
            sources.update(run_sources(args.run))
        except (FileNotFoundError, ValueError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if not args.no_baselines:
        sources["linear"] = "linear"
        sources["cv"] = "cv"
    t0 = time.perf_counter()
    try:
        res = evaluate(sources, scenes, samples=args.samples, seed=args.seed,
                       data_root=args.data_root, repeats=args.repeats)
    except (DataError, WeightsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res["wall_s"] = time.perf_counter() - t0
    protocols = ["per-agent", "joint"] if args.protocol == "both" else [args.protocol]
    print(format_tables(res, protocols))
    print(f"({res['wall_s']:.1f} s, samples={args.samples}, seed={args.seed}, "
          f"repeats={args.repeats})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    from kagt_jax.cli import run_cli

    sys.exit(run_cli(main))
