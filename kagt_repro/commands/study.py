"""The reproduction study (issue 8): train what is missing for the paper's tables.

    python bin/study.py --tables 1,3,4 [--seeds 0,1,2] [--workers N]   # train, resumable
    python bin/study.py --tables 3 --configs st_graph-a0 --scenes eth  # a part of it
    python bin/study.py --status                                       # done / running / ...
    python bin/study.py --list                                         # the runs, in order
    python bin/study.py --baselines                                    # results/baselines/
    python bin/study.py --field-metrics                                # add issue 21's metrics
    python bin/study.py --per-ped [--only GLOB]                        # per-pedestrian errors
    python bin/study.py --health [--only GLOB]                         # Base stress / health
    python bin/study.py --chosen [--seeds 0,1,2] [--workers N]         # Tables 1, 4 again
    python bin/study.py --chosen --tables 3                            # ... and Table 3
    python bin/study.py --tables 1 --backend ray --address auto \
        --runs-root /shared/kagt/runs                                  # on a Ray cluster

Seven configurations (kagt_repro.paper.STUDY) x 5 scenes x the seeds, 250 epochs each, run
``--workers`` at a time (default: one per core), each pinned to a core. The order puts the
most important numbers first: Table 1 with every seed, then Tables 3 and 4 with the first
seed, then their other seeds. A run whose ``results/runs/<name>/result.json`` is committed is
skipped; an interrupted one resumes from its checkpoint in ``--runs-root``; each finished run
is exported to ``results/runs/<name>/`` at once (commit it). ``--baselines`` evaluates the
released Social-STGCNN weights and the linear, cv and sampled-cv baselines on the test splits
with every sampler (the scv spreads chosen on the val splits) into
``results/baselines/<sampler>.json``. ``--field-metrics`` adds the field metrics (collisions,
TCC, KDE-NLL, TrajNet++ categories) to every committed ``result.json`` that lacks them, from
its own ``best.npz`` (no retraining; the best-of-K numbers are checked to stay the same).
``--per-ped`` writes each committed run's per-pedestrian test errors (``per_ped.npz``, for
the paired tests of the claims) where missing, again from its own ``best.npz``.
``--health`` adds the model health and the val stress test of committed runs exported
before issue 18 (default: the Base runs, ``*-base-a0-s[012]``) to
``results/screening/health.json``, where the report's stress goal reads them.
``--chosen`` trains Tables 1 and 4 again for the KAGT reading the screening chose (issue 18;
``kagt_repro.paper.chosen_specs``: st_graph, s_graph, t_graph at alpha 0.3, named with the
suffix ``-<reading>_tables``; the Base runs are kept).
``--backend ray`` trains each run as a Ray task on the cluster at ``--address`` (README,
"Studies on a cluster"); ``--runs-root`` must then be a folder every node shares.
Then ``python bin/report.py`` writes docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from kagt_jax.commands.options import add_backend, backend_kw


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--tables", default=None,
                   help="comma list of 1, 3, 4 (default: 1,3,4; with --chosen: 1,4, and "
                        "3 adds Table 3's alphas in the chosen reading)")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--scenes", default="all")
    p.add_argument("--configs", default=None,
                   help="only these configurations of the tables, e.g. st_graph-a0,base "
                        "(kagt_repro.paper.STUDY; default: all)")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--runs-root", default="runs/study")
    p.add_argument("--results", default="results/runs")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--status", action="store_true", help="print the status table and stop")
    g.add_argument("--list", action="store_true", help="print the runs in their order and stop")
    g.add_argument("--baselines", action="store_true",
                   help="evaluate the released weights and baselines into results/baselines/")
    p.add_argument("--chosen", action="store_true",
                   help="Tables 1 and 4 for the chosen KAGT reading instead of the study")
    g.add_argument("--field-metrics", action="store_true",
                   help="add the field metrics to every committed result.json lacking them")
    g.add_argument("--per-ped", action="store_true",
                   help="write per_ped.npz (per-pedestrian test errors) where missing")
    g.add_argument("--health", action="store_true",
                   help="cache the health and val stress test of older runs (default: the "
                        "Base runs) in results/screening/health.json")
    p.add_argument("--only", default=None,
                   help="with --per-ped (default *) or --health (default *-base-a0-s[012]): only "
                        "runs matching this glob")
    add_backend(p)
    return p.parse_args(argv)


def main(argv=None) -> int:
    a = parse_args(argv)
    from kagt_jax.runtime import configure

    configure()
    from kagt_jax.config import SCENES
    from kagt_repro.paper import chosen_specs, study_specs
    from kagt_repro.results import run_study

    if a.field_metrics:
        import json

        from kagt_repro.results import add_field_metrics

        folders = sorted(f for f in Path(a.results).iterdir() if (f / "result.json").is_file())
        todo = [f for f in folders
                if "categories" not in json.loads((f / "result.json").read_text())]
        print(f"{len(folders) - len(todo)} of {len(folders)} runs have the field metrics; "
              f"adding them to {len(todo)}", flush=True)
        for i, f in enumerate(todo, 1):
            got = add_field_metrics(f)
            print(f"[{i}/{len(todo)}] {f.name}: col1 {got['col1']:.4f} kde_nll "
                  f"{got['kde_nll']:.3f}", flush=True)
        return 0
    if a.per_ped:
        from kagt_repro.results import PER_PED, add_per_ped

        todo = sorted(f for f in Path(a.results).glob(a.only or "*")
                      if (f / "result.json").is_file() and not (f / PER_PED).is_file())
        print(f"writing {PER_PED} for {len(todo)} run(s)", flush=True)
        for i, f in enumerate(todo, 1):
            got = add_per_ped(f)
            print(f"[{i}/{len(todo)}] {f.name}: {got['n']} pedestrians, ade {got['ade']:.4f}",
                  flush=True)
        return 0
    if a.health:
        import json

        from kagt_repro.screening import HEALTH_CACHE, run_stress

        cache_file = Path(a.results).parent / "screening" / HEALTH_CACHE.name
        cache = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
        folders = sorted(f for f in Path(a.results).glob(a.only or "*-base-a0-s[012]")
                         if (f / "result.json").is_file())
        for i, f in enumerate(folders, 1):
            res = json.loads((f / "result.json").read_text())
            n = len(cache)
            h = run_stress(f, res, cache)
            known = len(cache) == n
            if not known:  # write as we go: each run costs minutes on a CPU
                cache_file.parent.mkdir(parents=True, exist_ok=True)
                cache_file.write_text(json.dumps(cache, indent=1, sort_keys=True) + "\n")
            print(f"[{i}/{len(folders)}] {f.name}: {'cached' if known else 'computed'}, x2 ade "
                  f"{h['stress']['scales']['2']['ade']:.3f}, x3 "
                  f"{h['stress']['scales']['3']['ade']:.3f}", flush=True)
        return 0
    if a.baselines:
        from kagt_repro.results import write_baselines

        for path in write_baselines(Path(a.results).parent / "baselines"):
            print(f"wrote {path}")
        return 0
    try:
        tables = [int(t) for t in (a.tables or ("1,4" if a.chosen else "1,3,4")).split(",")]
        seeds = [int(s) for s in a.seeds.split(",")]
        scenes = list(SCENES) if a.scenes == "all" else a.scenes.split(",")
        configs = a.configs.split(",") if a.configs else None
        specs = chosen_specs(seeds, scenes, tables) if a.chosen else \
            study_specs(tables, seeds, scenes, configs)
        kw = backend_kw(a)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.list:
        for i, s in enumerate(specs, 1):
            print(f"{i:>4}  {s.name}")
        return 0
    done = run_study(specs, a.runs_root, a.results, a.workers, status_only=a.status,
                     log=lambda m: print(m, flush=True), **kw)
    return 0 if a.status or done else 1



def cli() -> int:
    """The ``kagt-study`` entry point (and ``bin/study.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
