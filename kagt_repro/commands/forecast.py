"""Calibrated sampling and the learned sample set for committed runs, and the screening of
the forecaster (issue 32; docs/decisions.md, "A forecaster worth using").

    python bin/forecast.py --train --backbones baseaug,baserf         # a backbone's runs
    python bin/forecast.py --calibrate --backbones rb,rbaug          # tau (and coherence)
    python bin/forecast.py --fit-set --backbones rb --scenes hotel   # the learned sample set
    python bin/forecast.py --pair      # the set's samples paired across pedestrians (rule 5)
    python bin/forecast.py --per-ped --scenes eth,hotel,univ,zara1,zara2   # for the claims
    python bin/forecast.py --stress --scenes eth,hotel,univ,zara1,zara2 --seeds 0,1,2,3,4
                                        # the val stress test of each run's learned set
    python bin/forecast.py --report                                  # docs/forecaster.md

Each job reads one committed run folder (results/runs/<name>), chooses or fits on that run's
validation split only, scores the result on its test split, and writes into the folder
(result.json "calibrated"; sample_set.npz and sample_set.json): commit them. A folder that
already has its result is skipped (--redo does it again), so an interrupted job resumes.
"""

from __future__ import annotations

import argparse
import sys

from kagt_jax.commands.options import ints


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--train", action="store_true",
                   help="train the backbones' runs from their configs (fc.BACKBONE_CONFIGS; "
                        "resumable, each finished run exported to --results)")
    g.add_argument("--calibrate", action="store_true")
    g.add_argument("--fit-set", action="store_true")
    g.add_argument("--report", action="store_true",
                   help="render docs/forecaster.md from the committed runs (and print it)")
    g.add_argument("--stress", action="store_true",
                   help="the val stress test of each run's learned set (sample_set.json)")
    g.add_argument("--pair", action="store_true",
                   help="measure the pairing of each run's set across pedestrians "
                        "(SetConfig.assign; sample_set.json \"pairing\")")
    g.add_argument("--per-ped", action="store_true",
                   help="write each run's sample_set_per_ped.npz (for the claims)")
    p.add_argument("--backbones", default="rb",
                   help="comma list of rb, rbaug, rbrf, base, baseaug, baserf")
    p.add_argument("--scenes", default="eth,hotel,zara1")
    p.add_argument("--seeds", default=None, type=ints, help="comma list (default 0,1,2)")
    p.add_argument("--epochs", type=int, default=None,
                   help="with --fit-set (default: SetConfig.epochs, 20)")
    p.add_argument("--redo", action="store_true")
    p.add_argument("--workers", type=int, default=None, help="with --train")
    p.add_argument("--runs-root", default="runs/forecast", help="with --train")
    p.add_argument("--results", default="results/runs")
    a = p.parse_args(argv)
    import json
    from pathlib import Path

    from kagt_jax.runtime import configure

    configure()
    from kagt_jax.model.sample_set import SetConfig
    from kagt_jax.training.sample_set import SET_JSON
    from kagt_repro import final, pairing, per_ped
    from kagt_repro import forecaster as fc

    if a.report:
        from kagt_repro.front import forecaster_doc

        text = forecaster_doc(Path(a.results).parent)
        out = Path(fc.REPO_ROOT / "docs" / "forecaster.md")
        out.write_text(text)
        print(text)
        return 0
    bad = [b for b in a.backbones.split(",") if b not in fc.BACKBONES]
    if bad:
        print(f"error: unknown backbone(s) {bad}; known: {list(fc.BACKBONES)}", file=sys.stderr)
        return 2
    if a.train:
        return train(a)
    set_cfg = SetConfig() if a.epochs is None else SetConfig(epochs=a.epochs)
    for bb in a.backbones.split(","):
        for scene in a.scenes.split(","):
            for seed in a.seeds or fc.SCREEN_SEEDS:
                f = fc.folder_of(bb, scene, seed, a.results)
                if not (f / "result.json").is_file():
                    print(f"{f.name}: not committed yet, skipped", flush=True)
                    continue
                if a.pair:
                    if (f / SET_JSON).is_file() and (
                            "pairing" not in json.loads((f / SET_JSON).read_text()) or a.redo):
                        pairing.pair_folder(f, log=lambda m: print(m, flush=True))
                elif a.per_ped:
                    if (f / SET_JSON).is_file() and (
                            not (f / per_ped.SET_PER_PED).is_file() or a.redo):
                        print(f"{f.name}: {per_ped.add_set_per_ped(f).name}", flush=True)
                elif a.stress:
                    if (f / SET_JSON).is_file() and (
                            "stress" not in json.loads((f / SET_JSON).read_text()) or a.redo):
                        st = final.add_set_stress(f)
                        print(f"{f.name}: set stress x2 ADE {st['scales']['2']['ade']:.4f}, "
                              f"x3 {st['scales']['3']['ade']:.4f}", flush=True)
                elif a.calibrate:
                    done = "calibrated" in json.loads((f / "result.json").read_text())
                    if not done or a.redo:
                        fc.calibrate_folder(f, log=lambda m: print(m, flush=True))
                elif not (f / SET_JSON).is_file() or a.redo:
                    fc.fit_set_folder(f, set_cfg, log=lambda m: print(m, flush=True))
    return 0


def train(a) -> int:
    """``--train``: the screening cells of backbones that have a config of their own."""
    from kagt_repro import forecaster as fc
    from kagt_repro.results import run_study

    bbs = a.backbones.split(",")
    bad = [b for b in bbs if b not in fc.BACKBONE_CONFIGS]
    if bad:
        print(f"error: no training config for {bad}; known: {list(fc.BACKBONE_CONFIGS)}",
              file=sys.stderr)
        return 2
    specs = fc.train_specs(bbs, a.scenes.split(","), a.seeds or fc.SCREEN_SEEDS)
    done = run_study(specs, a.runs_root, a.results, a.workers,
                     log=lambda m: print(m, flush=True))
    return 0 if done else 1


def cli() -> int:
    """The ``kagt-forecast`` entry point (and ``bin/forecast.py``)."""
    from kagt_jax.cli import run_cli

    return run_cli(main)


if __name__ == "__main__":
    sys.exit(cli())
