"""Rule 5 of issue 32: pairing the learned set's samples across pedestrians
(``SetConfig.assign``, ``kagt_jax.model.sample_set.assign_indices``; docs/decisions.md,
"Rule 5").

``pair_folder(folder)``: the run's fitted set on its own val split without and with the
pairing (best of 20 per agent, joint ADE / FDE, Col-I, Col-II, COL), and every metric on its
test split with the pairing; stored in ``sample_set.json`` under ``"pairing"``.
``pairing_rule(root)``: the rule on the nine screening cells (validation only).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from kagt_jax.config import run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split, scene_key, scene_summary
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import SET_JSON, load_sample_set
from kagt_repro.forecaster import RESULTS, SCREEN_SCENES, SCREEN_SEEDS, _test, folder_of

VAL_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "col1", "col2", "col")
COL_DROP = 0.01  # the rule: mean val Col-I at least this much lower ...
JOINT_RISE = 0.005  # ... and mean val joint ADE at most this much higher (m)


def pair_folder(folder, data_root=None, log=print) -> dict:
    """Measure the pairing on one run with a fitted set (module docstring); returns what it
    stores."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    set_vars, set_cfg = load_sample_set(folder)
    data_cfg = run_data_config(cfg)
    val = load_split(cfg.scene, "val", data_cfg, data_root)
    out: dict = {}
    for name, on in (("val_off", False), ("val_on", True)):
        src = SampleSetSource((cfg.model, variables),
                              (set_vars, dataclasses.replace(set_cfg, assign=on)))
        per = evaluate_split(src, val, 20, scene_key(0, cfg.scene), data_cfg, scene=cfg.scene,
                             metrics=("col1", "col2", "col"))
        s = scene_summary(per)
        out[name] = {k: float(s[k]) for k in VAL_KEYS}
    on = SampleSetSource((cfg.model, variables),
                         (set_vars, dataclasses.replace(set_cfg, assign=True)))
    out["test"] = _test(on, cfg, data_root)
    out["commit"] = loaded_commit()
    p = folder / SET_JSON
    rep = json.loads(p.read_text())
    rep["pairing"] = out
    p.write_text(json.dumps(rep, indent=1) + "\n")
    v0, v1 = out["val_off"], out["val_on"]
    log(f"{folder.name} pairing: val Col-I {v0['col1']:.4f} -> {v1['col1']:.4f}, joint ADE "
        f"{v0['joint_ade']:.4f} -> {v1['joint_ade']:.4f} (per-agent ADE {v0['ade']:.4f} -> "
        f"{v1['ade']:.4f}); test Col-I {out['test']['col1']:.4f}")
    return out


def pairing_rule(root=RESULTS / "runs", scenes=SCREEN_SCENES, seeds=SCREEN_SEEDS) -> dict:
    """Rule 5 on the screening cells: the mean val numbers without and with the pairing, and
    ``"chosen"`` (True / False; None while a cell lacks its measurement)."""
    cells = []
    for sc in scenes:
        for sd in seeds:
            f = folder_of("rb", sc, sd, root) / SET_JSON
            rep = json.loads(f.read_text()) if f.is_file() else {}
            if "pairing" in rep:
                cells.append(rep["pairing"])
    n = len(scenes) * len(seeds)
    mean = lambda part: {k: float(np.mean([c[part][k] for c in cells])) for k in VAL_KEYS}
    if len(cells) < n:
        return {"cells": len(cells), "of": n, "chosen": None}
    off, on = mean("val_off"), mean("val_on")
    chosen = (on["col1"] <= off["col1"] - COL_DROP
              and on["joint_ade"] <= off["joint_ade"] + JOINT_RISE)
    return {"cells": n, "of": n, "val_off": off, "val_on": on, "chosen": bool(chosen)}


def section(root=RESULTS / "runs") -> list[str]:
    """The markdown of rule 5 for docs/forecaster.md (empty before any cell is measured)."""
    r = pairing_rule(root)
    if r["chosen"] is None:
        return [] if not r["cells"] else [
            f"Rule 5 (pairing): {r['cells']} of {r['of']} screening cells measured.", ""]
    off, on = r["val_off"], r["val_on"]
    lines = ["## Rule 5: the set's samples paired across pedestrians", "",
             "`SetConfig.assign` (docs/decisions.md, \"Rule 5\"): each pedestrian keeps its own "
             "20 tracks, their order is chosen so that sample k of neighbours collide less. "
             f"Mean over the {r['of']} screening cells, each run's val split "
             "(`python bin/forecast.py --pair`):", "",
             "| | ADE | FDE | joint ADE | joint FDE | Col-I | Col-II | COL |",
             "|---|---|---|---|---|---|---|---|"]
    for name, v in (("unpaired", off), ("paired", on)):
        lines.append(f"| {name} | " + " | ".join(f"{v[k]:.4f}" for k in VAL_KEYS) + " |")
    lines += ["", f"- the rule (Col-I at least {COL_DROP} lower, joint ADE at most "
              f"{JOINT_RISE} m higher): **{'paired' if r['chosen'] else 'unpaired'}**", ""]
    return lines


__all__ = ["COL_DROP", "JOINT_RISE", "pair_folder", "pairing_rule", "section"]
