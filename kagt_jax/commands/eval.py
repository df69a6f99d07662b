"""Evaluate released weights, trained runs and baselines on test splits (ETH/UCY or yours).

    python bin/eval.py --weights social-stgcnn --samples 20 --scene all
    python bin/eval.py --weights social-stgcnn,kagt,kagt_study,base --baselines linear,cv,scv
    python bin/eval.py --run runs/hotel-st_graph-a0.3-s0 --scene hotel --json out.json
    python bin/eval.py --data-root DIR --scene pets,mall --weights social-stgcnn:zara1
    python bin/eval.py --files my_tracks/ --weights social-stgcnn:zara1 --plot-dir plots
    python bin/eval.py --run results/runs/eth-st_graph-a0.3-s2 --health --stress

A scene is any folder under the data root with a test/ folder of trajectory files; --files
takes loose files or folders as one test set. Plain --weights social-stgcnn pairs each
ETH/UCY scene with the released model that held it out; social-stgcnn:SCENE picks one
model for any data.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from kagt_jax.commands.options import ProgressBar, add_conversion, conversion, files_name
from kagt_jax.errors import UserError
from kagt_jax.evaluation.baselines import BASELINES
from kagt_jax.evaluation.metrics import METRICS, default_metrics
from kagt_jax.model.rng import STREAMS_VERSION
from kagt_jax.model.sampling import NOISE_SAMPLERS


def _weights_help() -> str:
    """The ``--weights`` help, from the model registry (``kagt_jax.pretrained``)."""
    from kagt_jax.pretrained import ALIASES, PRETRAINED

    named = "; ".join(f"{n} ({PRETRAINED[n].label})" for n in PRETRAINED)
    return ("a comma list of rows. Released weights: social-stgcnn (each ETH/UCY scene with "
            "its held-out model), social-stgcnn:SCENE (that one model, for any data). Models "
            "trained here (each ETH/UCY scene with the committed run that held it out, its "
            f"seed chosen on validation; NAME:SCENE for any data): {named}. Old names "
            f"{', '.join(ALIASES)} still work; none: no model (default: social-stgcnn "
            "unless --run)")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--weights", default=None, metavar="SPEC", help=_weights_help())
    p.add_argument("--weights-dir", default=None,
                   help="folder of social_stgcnn_<scene>.npz (default: the package's copy, "
                        "kagt_jax/assets/social_stgcnn)")
    p.add_argument("--run", nargs="+", default=[], metavar="DIR",
                   help="trained run folder(s): evaluates each one's best checkpoint")
    p.add_argument("--scene", default="all",
                   help="'all' (every scene under the data root) or a comma list of names")
    p.add_argument("--files", nargs="+", default=None, metavar="PATH",
                   help="evaluate these trajectory files (or folders of them) as one test set")
    p.add_argument("--name", default=None,
                   help="the column name of the --files test set (default: after the path)")
    p.add_argument("--plot-dir", default=None, metavar="DIR",
                   help="save pictures of test windows of each model here (needs matplotlib)")
    p.add_argument("--plot-windows", type=int, default=4, metavar="K",
                   help="with --plot-dir: this many windows per scene, evenly spread (default 4)")
    p.add_argument("--samples", type=int, default=20, help="K for best-of-K (default 20)")
    p.add_argument("--protocol", choices=["per-agent", "joint", "both"], default="per-agent")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--streams", type=int, choices=[1, STREAMS_VERSION], default=STREAMS_VERSION,
                   help=f"random-stream version of the sampling keys (default "
                        f"{STREAMS_VERSION}; 1 reproduces results recorded before the named "
                        "streams, e.g. results/baselines/mc.json)")
    p.add_argument("--sampler", choices=list(NOISE_SAMPLERS), default="mc",
                   help="how the K samples are drawn: mc (independent per step, the "
                        "reference's), qmc (randomised Sobol over the 24-d future), coherent "
                        "(noise correlated across the 12 steps)")
    p.add_argument("--calibrated", choices=["mc", "coherent"], default=None,
                   help="score the named models (--weights NAME) with each run's own "
                        "sampling, chosen on its val split (tau, and for coherent its "
                        "coherence; python bin/forecast.py --calibrate); rows are labelled")
    p.add_argument("--coherence", type=float, default=1.0,
                   help="with --sampler coherent: the step-to-step noise correlation (0..1)")
    p.add_argument("--repeats", type=int, default=1,
                   help="average over this many sampling seeds (seed, seed+1, ...)")
    p.add_argument("--no-baselines", action="store_true", help="omit the baseline rows")
    p.add_argument("--baselines", default="linear,cv",
                   help="baseline rows, a comma list of linear, cv, scv (sampled constant "
                        "velocity, its heading and speed spreads chosen on each scene's val "
                        "split) and fan (a fixed fan of K constant-velocity tracks, 5 "
                        "headings x K/5 speeds, their spreads chosen on each scene's val "
                        "split); default linear,cv")
    p.add_argument("--scv-spreads", default=None, metavar="H,S|tune",
                   help="fix the scv spreads (heading sd in radians, relative speed sd); "
                        "'tune' chooses them again on the val splits. Default: on ETH/UCY the "
                        "spreads chosen on the val splits and stored in "
                        "results/baselines/mc.json (bin/study.py --baselines), where --samples "
                        "and --seed match them; else tune")
    p.add_argument("--fan-spreads", default=None, metavar="H,S",
                   help="fix the fan's spreads (largest heading offset in radians, speed "
                        "step: factors 1-2S, 1-S, 1, 1+S); default: chosen on each scene's "
                        "val split")
    p.add_argument("--metrics", default="default", metavar="LIST",
                   help="the metric tables beyond ADE/FDE, K = 1, NLL and Var: a comma list of "
                        f"{', '.join(METRICS)}, kde_nll; 'default' (all but kde_nll and the "
                        "collision rates over the samples, col1, col2 and col, which cost "
                        "O(K T N^2): ask for them by name), 'all' or 'none'")
    p.add_argument("--kde-samples", type=int, default=None, metavar="N",
                   help="samples drawn for kde_nll (default 1000: two sampling seeds agree to "
                        "0.011 nats on hotel, scripts/kde_samples.py); implies kde_nll")
    p.add_argument("--by-category", action="store_true",
                   help="also every metric per TrajNet++ category (static, linear, "
                        "interacting, non-linear; from the ground truth), pooled over scenes")
    p.add_argument("--data-root", default=None)
    p.add_argument("--min-peds", type=int, default=None, metavar="N", help="a window needs N "
                   "pedestrians in all its frames (default 2; 1 scores pedestrians alone too)")
    add_conversion(p)
    p.add_argument("--json", default=None, metavar="PATH", help="also write the results here")
    p.add_argument("--health", action="store_true",
                   help="with --run: each run's BatchNorm running variances and test-time "
                        "gains, with a warning on a collapsed layer (no test split is read)")
    p.add_argument("--stress", action="store_true",
                   help="with --run: the stress test on each run's val split (walkers 1.5, 2 "
                        "and 3 times faster; best-of---samples ADE/FDE, NLL, constant velocity)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar (there is none either when stderr is not a terminal)")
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
    if not 0.0 <= args.coherence <= 1.0:
        return f"--coherence must be in [0, 1] (got {args.coherence})"
    bad = [b for b in args.baselines.split(",") if b.strip() and b.strip() not in BASELINES]
    if bad:
        return f"--baselines: unknown {', '.join(bad)} (expected {', '.join(BASELINES)})"
    if args.scv_spreads not in (None, "tune"):
        try:
            h, sp = (float(x) for x in args.scv_spreads.split(","))
            assert h >= 0 and sp >= 0
        except (ValueError, AssertionError):
            return f"--scv-spreads must be two numbers >= 0, H,S (got {args.scv_spreads!r})"
    if args.fan_spreads is not None:
        try:
            h, sp = (float(x) for x in args.fan_spreads.split(","))
            assert h >= 0 and 0 <= sp < 0.5
        except (ValueError, AssertionError):
            return (f"--fan-spreads must be H,S with H >= 0 and 0 <= S < 0.5 "
                    f"(got {args.fan_spreads!r})")
    try:
        metric_names(args)
    except ValueError as e:
        return str(e)
    if args.kde_samples is not None and args.kde_samples < 2:
        return f"--kde-samples must be >= 2 (got {args.kde_samples})"
    if args.plot_windows < 1:
        return f"--plot-windows must be >= 1 (got {args.plot_windows})"
    if args.files and args.scene != "all":
        return "--files and --scene both choose the test data; give one of them"
    if (args.health or args.stress) and not args.run:
        return "--health and --stress look at trained runs: give --run DIR"
    if args.json and Path(args.json).is_dir():
        return f"--json {args.json} is a folder; give a file path"
    from kagt_jax.evaluation.evaluate import EVAL_NODES_PER_BATCH as slots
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
    from kagt_jax.commands.options import window_rule
    from kagt_jax.config import DataConfig
    from kagt_jax.data import (
        DataError,
        collect_files,
        load_files,
        load_split,
        resolve_data_root,
        resolve_scenes,
    )
    from kagt_jax.data.report import rate_hint, split_steps, summary_line
    from kagt_jax.evaluation.evaluate import DEFAULT_KDE_SAMPLES, evaluate
    from kagt_jax.evaluation.sources import calibrated_source, parse_pretrained, weights_source
    from kagt_jax.evaluation.tables import format_category_tables, format_tables
    from kagt_jax.model.weights import WeightsError

    data_cfg = DataConfig(**conversion(args), **window_rule(args))
    t0 = time.perf_counter()
    if args.health or args.stress:
        return health_main(args)
    try:
        if args.files:
            files = collect_files(args.files)
            name = args.name or files_name(args.files)
            splits = {name: load_files(files, name, data_cfg)}
        else:
            root = resolve_data_root(args.data_root)
            scenes = resolve_scenes(root, args.scene, "test")
            splits = {s: load_split(s, "test", data_cfg, root) for s in scenes}
        for sname, sp in splits.items():
            print(summary_line(sp.report), file=sys.stderr)
            for w in sp.report["warnings"]:
                print(f"warning: {w}", file=sys.stderr)
            if args.files and args.fps is None and args.frame_step is None:
                hint = rate_hint(split_steps(sp), sname)
                if hint:
                    print(f"warning: {hint}", file=sys.stderr)
        sources: dict = {}
        weights = args.weights or ("none" if args.run else "social-stgcnn")
        for spec in [] if weights == "none" else [w.strip() for w in weights.split(",")]:
            if args.calibrated and parse_pretrained(spec) is not None:
                row, source = calibrated_source(spec, args.calibrated)
            else:
                row, source = weights_source(spec, args.weights_dir)
            for s in splits:  # fail before any evaluation when a scene has no model
                source(s)
            sources[row] = source
        if args.run:
            from kagt_jax.evaluation.sources import run_sources

            sources.update(run_sources(args.run, scenes=list(splits)))
        if not args.no_baselines:
            for b in [x.strip() for x in args.baselines.split(",") if x.strip()]:
                if b == "fan":
                    sources["fan"] = fan_source(args, splits, data_cfg,
                                                None if args.files else root)
                elif BASELINES[b].sampled:
                    sources["scv"] = scv_source(args, splits, data_cfg,
                                                None if args.files else root)
                else:
                    sources[b] = b
        metrics, kde = metric_names(args)
        cells = len(splits) * sum(1 if isinstance(s, str) else args.repeats
                                  for s in sources.values())
        bar = ProgressBar(cells, f"scoring {len(sources)} rows x {len(splits)} scenes",
                          args.quiet)
        try:
            res = evaluate(sources, samples=args.samples, seed=args.seed, data_cfg=data_cfg,
                           repeats=args.repeats, splits=splits, sampler=args.sampler,
                           coherence=args.coherence, metrics=metrics,
                           kde_samples=(args.kde_samples or DEFAULT_KDE_SAMPLES) if kde else 0,
                           by_category=args.by_category, streams=args.streams,
                           progress=bar.step)
        finally:
            bar.close()
    except (DataError, WeightsError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.plot_dir:
        from kagt_jax.evaluation.evaluate import scene_key
        from kagt_jax.evaluation.plots import plot_models

        written = plot_models(sources, splits, args.plot_dir, args.plot_windows, args.samples,
                              data_cfg, scene_key_of=lambda sc: scene_key(args.seed, sc,
                                                                          args.streams))
        print(f"{len(written)} picture(s) in {args.plot_dir}", file=sys.stderr)
    res["wall_s"] = time.perf_counter() - t0
    if "fan" in sources:  # the spreads each scene's val split chose (or --fan-spreads)
        sp = sources["fan"].spreads
        res["fan_spreads"] = ({k: list(v) for k, v in sp.items()} if isinstance(sp, dict)
                              else list(sp))
    protocols = ["per-agent", "joint"] if args.protocol == "both" else [args.protocol]
    print(format_tables(res, protocols))
    if args.by_category:
        print(format_category_tables(res))
    print(f"({res['wall_s']:.1f} s, samples={args.samples}, seed={args.seed}, "
          f"repeats={args.repeats})")
    if args.json:
        from kagt_jax.provenance import provenance

        _write_json(args.json, {**res, "provenance": provenance()})
    return 0


def metric_names(args) -> tuple[list[str], bool]:
    """``(names of METRICS, whether kde_nll)`` from ``--metrics`` and ``--kde-samples``."""
    want = [m.strip() for m in args.metrics.split(",") if m.strip()]
    names, kde = [], args.kde_samples is not None
    for m in want:
        if m == "default":
            names += list(default_metrics())
        elif m == "all":
            names, kde = names + list(METRICS), True
        elif m == "kde_nll":
            kde = True
        elif m in METRICS:
            names.append(m)
        elif m != "none":
            raise UserError(f"--metrics: unknown {m!r} (expected {', '.join(METRICS)}, "
                             "kde_nll, default, all or none)")
    return list(dict.fromkeys(names)), kde


def health_main(args) -> int:
    """``--health`` / ``--stress``: per run, its BatchNorm health and its val stress test."""
    from kagt_jax.evaluation.health import (
        bn_health,
        format_health,
        format_stress,
        stress_split,
        stress_test,
    )
    from kagt_jax.training.rundir import load_run_variables

    out = {}
    try:
        for path in args.run:
            cfg, variables = load_run_variables(path)
            name = Path(path).resolve().name
            out[name] = {}
            if args.health:
                out[name]["health"] = h = bn_health(variables, cfg.model.bn_eps, cfg.model)
                print(format_health(name, h))
            if args.stress:
                out[name]["stress"] = st = stress_test(cfg, variables,
                                                       stress_split(cfg, args.data_root),
                                                       samples=args.samples, seed=args.seed,
                                                       streams=args.streams)
                print(format_stress(name, st))
    except (UserError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.json:
        _write_json(args.json, out)
    return 0


def _write_json(path, obj) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(obj, indent=2))


def scv_source(args, splits, data_cfg, root):
    """The sampled-CV row: fixed ``--scv-spreads``, or per scene the best on its val split."""
    from kagt_jax.data.layout import default_data_root
    from kagt_jax.evaluation.sources import sampled_cv_source, stored_scv_spreads

    log = lambda m: print(m, file=sys.stderr)
    spreads = None
    if args.scv_spreads not in (None, "tune"):
        spreads = tuple(float(x) for x in args.scv_spreads.split(","))
    elif args.scv_spreads is None and root is not None and \
            Path(root).resolve() == default_data_root().resolve():  # the stored are ETH/UCY's
        spreads = stored_scv_spreads(list(splits), args.samples, args.seed)
        if spreads is not None:
            log("scv: the spreads chosen on the val splits, as stored in "
                "results/baselines/mc.json (--scv-spreads tune chooses them again)")
    return sampled_cv_source(splits, args.samples, args.seed, data_cfg, root, spreads, log=log)


def fan_source(args, splits, data_cfg, root):
    """The CV-fan row: fixed ``--fan-spreads``, or per scene the best on its val split."""
    from kagt_jax.evaluation.sources import cv_fan_source

    spreads = None
    if args.fan_spreads is not None:
        spreads = tuple(float(x) for x in args.fan_spreads.split(","))
    return cv_fan_source(splits, args.samples, data_cfg, root, spreads,
                         log=lambda m: print(m, file=sys.stderr))


def cli() -> int:
    """The ``kagt-eval`` entry point (and ``bin/eval.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
