"""The learned sets of the all-scenes candidates (docs/decisions.md, "One model for new
places"): ``SetConfig()``'s head fitted on each run's frozen model with the bundled
``eth_ucy`` scene's train split, its epoch chosen on that scene's val split, saved into the run
folder (``sample_set.npz`` / ``.json``). There is no test split: nothing is scored on one.

    python scripts/fit_all_scenes.py RUN_DIR ... [--out results/runs]

Each finished training folder is first exported like a committed run (its config, history,
best.json and best variables, ``best.npz``, under ``--out`` with the folder's name; no
result.json: there is no test split), then its set is fitted there.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from kagt_jax.model.sample_set import SetConfig
from kagt_jax.provenance import loaded_commit, provenance
from kagt_jax.training.rundir import RunDir, load_run_variables
from kagt_jax.training.sample_set import fit_sample_set, save_sample_set
from kagt_jax.training.variables import save_variables_npz


def export(run_dir, out_root) -> Path:
    run = RunDir(run_dir)
    _, variables = load_run_variables(run.path)
    dest = Path(out_root) / run.path.name
    dest.mkdir(parents=True, exist_ok=True)
    for f in ("config.json", "metrics.jsonl", "best.json", "format.json"):
        if (run.path / f).is_file():
            shutil.copyfile(run.path / f, dest / f)
    save_variables_npz(dest / "best.npz", variables)
    (dest / "all_scenes.json").write_text(json.dumps(
        {**provenance(), "best": run.read_best(), "test": None,
         "note": "trained on the train files of all five ETH/UCY scenes: no held-out scene"},
        indent=1) + "\n")
    run.close()
    return dest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default="results/runs")
    a = p.parse_args(argv)
    for run_dir in a.runs:
        folder = str(export(run_dir, a.out))
        set_vars, report = fit_sample_set(folder, SetConfig())
        save_sample_set(folder, set_vars, report, {"commit": loaded_commit(),
                                                   "run": folder.rstrip("/").split("/")[-1]})
        print(f"{folder}: val best-of-20 ADE {report['val_ade']:.4f} FDE "
              f"{report['val_fde']:.4f} at epoch {report['best_epoch'] + 1}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
