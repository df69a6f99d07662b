"""Copy the named pretrained models into the package: ``kagt_jax/assets/pretrained``.

For every name of ``PRETRAINED`` and every ETH/UCY scene, the committed run of
``results/runs`` that validation picks (``pretrained_run(name, scene, RESULTS_RUNS)``: the
held-out scene's run among the study seeds with the lowest best validation NLL) is copied
with the files a model needs (``best.npz``, ``config.json`` and ``best.json``, which holds
the validation loss the pick was made by; for ``kagt_plus`` also the fitted
``sample_set.npz`` / ``.json``; ``calibrated.json``, the run's calibration choices, where it
has them), and the sampled-CV spreads chosen on the val
splits (``results/baselines/mc.json``) go to ``scv.json``. An installed wheel then serves
``--weights kagt`` and ``Predictor.from_spec("kagt:hotel")`` without a checkout.

    python scripts/bundle_pretrained.py           # rewrite the bundle
    python scripts/bundle_pretrained.py --check   # exit 1 if it is not what results/ gives
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
import tempfile
from pathlib import Path

from kagt_jax.config import REPO_ROOT, SCENES
from kagt_jax.evaluation.sources import (
    ALL,
    BUNDLED,
    CALIBRATED_JSON,
    PRETRAINED,
    RESULTS_RUNS,
    pretrained_run,
)
from kagt_jax.model.weights import WeightsError

FILES = ("best.npz", "config.json", "best.json")
SET_FILES = ("sample_set.npz", "sample_set.json")  # for a model with a learned sample set


def build(out: Path, runs=RESULTS_RUNS) -> list[str]:
    """Write the bundle into ``out``; returns the run folders copied."""
    out.mkdir(parents=True, exist_ok=True)
    picked: dict[Path, bool] = {}
    for name in PRETRAINED:
        for scene in (*SCENES, ALL):
            try:
                run = pretrained_run(name, scene, runs)
            except WeightsError:
                continue
            picked[run] = picked.get(run, False) or PRETRAINED[name].sample_set
    for src, with_set in sorted(picked.items()):
        dst = out / src.name
        dst.mkdir()
        for f in FILES + (SET_FILES if with_set else ()):
            if (src / f).is_file():
                shutil.copyfile(src / f, dst / f)
        cal = json.loads((src / "result.json").read_text()).get("calibrated") \
            if (src / "result.json").is_file() else None
        if cal:  # the val choices (--calibrated), without the test numbers
            keep = {k: {f: v[f] for f in ("sampler", "tau", "coherence", "val_ade", "val_fde")}
                    for k, v in cal.items() if isinstance(v, dict)}
            (dst / CALIBRATED_JSON).write_text(json.dumps(keep, indent=1, sort_keys=True) + "\n")
    mc = json.loads((REPO_ROOT / "results" / "baselines" / "mc.json").read_text())
    scv = {k: mc[k] for k in ("samples", "seed", "scv_spreads")}
    (out / "scv.json").write_text(json.dumps(scv, indent=1, sort_keys=True) + "\n")
    return sorted(p.name for p in picked)


def same_tree(a: Path, b: Path) -> bool:
    c = filecmp.dircmp(a, b)
    if c.left_only or c.right_only or c.diff_files or c.funny_files:
        return False
    _, mismatch, errors = filecmp.cmpfiles(a, b, c.common_files, shallow=False)
    return not mismatch and not errors and all(same_tree(a / d, b / d) for d in c.common_dirs)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        names = build(Path(tmp) / "pretrained")
        if a.check:
            ok = BUNDLED.is_dir() and same_tree(Path(tmp) / "pretrained", BUNDLED)
            print("the bundle is current" if ok else
                  "the bundle differs from results/: run python scripts/bundle_pretrained.py")
            return 0 if ok else 1
        if BUNDLED.exists():
            shutil.rmtree(BUNDLED)
        shutil.copytree(Path(tmp) / "pretrained", BUNDLED)
    print(f"{len(names)} runs bundled under {BUNDLED}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
