"""Issue 32, a forecaster worth using: calibrated sampling and the learned sample set for the
committed runs, and the screening that chooses ``kagt_plus`` on validation.

Per committed run (``results/runs/<name>``):

- ``calibrate_folder``: ``result.json`` gains ``"calibrated"``: for ``mc`` and
  ``coherent``, the tau (and coherence) chosen on the run's val split, the val numbers of
  the grid, and the test numbers (every metric) with that choice;
- ``fit_set_folder``: ``sample_set.npz`` / ``sample_set.json`` (the head fitted on the
  frozen run, its val curve and choice, and its test numbers).

``screen()`` reads those files for the screening cells (eth, hotel, zara1 x seeds 0-2) and
applies the rule of docs/decisions.md ("A forecaster worth using": validation only);
``render()`` writes ``docs/forecaster.md``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT, run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.calibration import calibrate
from kagt_jax.evaluation.evaluate import (
    DEFAULT_KDE_SAMPLES,
    Calibrated,
    SampleSetSource,
    evaluate,
)
from kagt_jax.model.sample_set import SetConfig
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.queue import RunSpec
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import (
    SET_JSON,
    fit_sample_set,
    save_sample_set,
)

SCREEN_SCENES = ("eth", "hotel", "zara1")
SCREEN_SEEDS = (0, 1, 2)
RESULTS = REPO_ROOT / "results"
# The backbones, by the tag of their committed run folders: KAGT rb (the Tables' runs), the
# screened augmentations, the Base.
BACKBONES = {"rb": ("st_graph", 0.3, "rb_tables"), "rbaug": ("st_graph", 0.3, "rbaug"),
             "rbrf": ("st_graph", 0.3, "rbrf"), "base": ("base", 0.0, None),
             "baseaug": ("base", 0.0, "baseaug"), "baserf": ("base", 0.0, "baserf"),
             "rbwide": ("st_graph", 0.3, "rbwide")}
# The backbones trained for this issue from a config of their own (``bin/forecast.py
# --train``): the Base with KAGT's two screened augmentations (docs/decisions.md, rule 2b).
BACKBONE_CONFIGS = {"baseaug": "configs/repro/screen_baseaug.toml",
                    "baserf": "configs/repro/screen_baserf.toml",
                    # issue 49: the rb runs with a 16-wide encoder (docs/decisions.md, "A
                    # wider encoder for the set")
                    "rbwide": "configs/repro/screen_rbwide.toml"}
SUMMARY_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde", "nll",
                "kde_nll", "col1", "col1_k1", "col2", "col2_k1", "col", "miss_rate", "tcc")
TIE_M = 0.005  # the rule's tie margin on the mean val ADE
# Rule 2b (docs/decisions.md): the Base's augmentation among these, simplest first.
BASE_OPTIONS = ("base", "baseaug", "baserf")


def train_specs(backbones, scenes=SCREEN_SCENES, seeds=SCREEN_SEEDS) -> list:
    """The runs of ``backbones`` (keys of ``BACKBONE_CONFIGS``), scene outer, seed, then
    backbone innermost (a partial job still compares the options on one scene)."""
    return [RunSpec(str(REPO_ROOT / BACKBONE_CONFIGS[b]), scene=sc, seed=sd,
                    tag=BACKBONES[b][2]) for sc in scenes for sd in seeds for b in backbones]


def folder_of(backbone: str, scene: str, seed: int, root=RESULTS / "runs") -> Path:
    v, a, tag = BACKBONES[backbone]
    name = f"{scene}-{v}-a{a:g}-s{seed}" + (f"-{tag}" if tag else "")
    return Path(root) / name


def _test(source, cfg, data_root=None) -> dict:
    """Every metric of ``source`` on the run's test scene (and its categories)."""
    data_cfg = run_data_config(cfg)
    splits = {cfg.scene: load_split(cfg.scene, "test", data_cfg, data_root)}
    res = evaluate({"m": source}, samples=20, seed=0, data_cfg=data_cfg, splits=splits,
                   kde_samples=DEFAULT_KDE_SAMPLES, by_category=True)
    s = res["models"]["m"]["scenes"][cfg.scene]
    out = {k: float(s[k]) for k in SUMMARY_KEYS if k in s}
    out["n_peds"] = int(s["n_peds"])
    out["categories"] = {c: {k: float(v[k]) for k in ("n_peds", "ade", "fde", "mean_ade")}
                         for c, v in res["models"]["m"]["categories"][cfg.scene].items()}
    return out


def calibrate_folder(folder, data_root=None, log=print) -> dict:
    """Choose tau (mc) and tau + coherence (coherent) on the run's val split, score both on
    its test split, store them in ``result.json`` under ``"calibrated"``; returns that."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    data_cfg = run_data_config(cfg)
    val = load_split(cfg.scene, "val", data_cfg, data_root)
    chosen = calibrate(cfg.model, variables, val, data_cfg)
    for sampler, c in chosen.items():
        c["test"] = _test(Calibrated((cfg.model, variables), c), cfg, data_root)
        log(f"{folder.name} {sampler}: tau {c['tau']:g} coherence {c['coherence']:g} "
            f"(val ADE {c['val_ade']:.4f}); test {c['test']['ade']:.4f} / "
            f"{c['test']['fde']:.4f}")
    chosen["commit"] = loaded_commit()
    res_path = folder / "result.json"
    res = json.loads(res_path.read_text())
    res["calibrated"] = chosen
    res_path.write_text(json.dumps(res, indent=2) + "\n")
    return chosen


def fit_set_folder(folder, set_cfg: SetConfig | None = None, data_root=None,
                   log=print) -> dict:
    """Fit the learned sample set on the run, score it on the test split, save both."""
    folder = Path(folder)
    set_cfg = set_cfg or SetConfig()
    cfg, variables = load_run_variables(folder)
    set_vars, report = fit_sample_set(folder, set_cfg, data_root, log, run=(cfg, variables))
    test = _test(SampleSetSource((cfg.model, variables), (set_vars, set_cfg)), cfg, data_root)
    report = {**report, "test": test, "commit": loaded_commit(), "run": folder.name}
    save_sample_set(folder, set_vars, report)
    log(f"{folder.name} set: val ADE {report['val_ade']:.4f}; test {test['ade']:.4f} / "
        f"{test['fde']:.4f}, K=1 {test['mean_ade']:.4f}, KDE-NLL {test['kde_nll']:.3f}")
    return report


# ----------------------------------------------------------------------------- screening

def _cell_numbers(backbone: str, scene: str, seed: int, root) -> dict:
    """The candidates' val and test numbers in one cell (None where not computed yet)."""
    f = folder_of(backbone, scene, seed, root)
    out: dict = {}
    if not (f / "result.json").is_file():
        return out
    res = json.loads((f / "result.json").read_text())
    cal = res.get("calibrated") or {}
    if "mc" in cal:
        tau1 = [g for g in cal["mc"]["grid"] if g[0] == 1.0][0]
        out["mc"] = {"val_ade": tau1[2], "val_fde": tau1[3], "test_ade": res["ade"],
                     "test_fde": res["fde"]}
    for s in ("mc", "coherent"):
        if s in cal:
            c = cal[s]
            out[f"{s}-cal"] = {"val_ade": c["val_ade"], "val_fde": c["val_fde"],
                               "test_ade": c["test"]["ade"], "test_fde": c["test"]["fde"],
                               "tau": c["tau"], "coherence": c["coherence"]}
    if (f / SET_JSON).is_file():
        r = json.loads((f / SET_JSON).read_text())
        out["set"] = {"val_ade": r["val_ade"], "val_fde": r["val_fde"],
                      "test_ade": r["test"]["ade"], "test_fde": r["test"]["fde"]}
    return out


def screen(root=RESULTS / "runs", scenes=SCREEN_SCENES, seeds=SCREEN_SEEDS) -> dict:
    """The screening table and the choices of the rule (docs/decisions.md)."""
    rows: dict[str, list] = {}
    for bb in ("rb", "rbaug", "rbrf", *BASE_OPTIONS):
        for sc in scenes:
            for sd in seeds:
                for cand, nums in _cell_numbers(bb, sc, sd, root).items():
                    if bb in BASE_OPTIONS and cand != "mc":
                        continue  # rule 2b compares the Base's options with the paper's sampler
                    rows.setdefault(f"{bb} {cand}", []).append({"scene": sc, "seed": sd,
                                                                 **nums})
    n_cells = len(scenes) * len(seeds)
    summary = {}
    for name, cells in rows.items():
        summary[name] = {"n": len(cells),
                         **{k: float(np.mean([c[k] for c in cells]))
                            for k in ("val_ade", "val_fde", "test_ade", "test_fde")}}

    def choose(names):
        full = [n for n in names if summary.get(n, {}).get("n") == n_cells]
        if len(full) < len(names):
            return None  # a candidate is not complete (or not there at all): no choice yet
        best = min(summary[n]["val_ade"] for n in full)
        tied = [n for n in full if summary[n]["val_ade"] <= best + TIE_M]
        return min(tied, key=lambda n: (summary[n]["val_fde"], names.index(n)))

    aug = choose(["rb mc", "rbaug mc", "rbrf mc"])
    chosen_bb = aug.split()[0] if aug else None
    fc = ["rb mc-cal", "rb coherent-cal", "rb set"]
    if chosen_bb and chosen_bb != "rb":
        fc.append(f"{chosen_bb} set")
    forecaster = choose(fc) if aug else None
    # Until rule 2 can choose, rule 3 among the candidates that do not depend on it.
    provisional = None if forecaster else choose(fc[:3])
    base_aug = choose([f"{b} mc" for b in BASE_OPTIONS])
    return {"rows": rows, "summary": summary, "augmentation": aug, "forecaster": forecaster,
            "base_augmentation": base_aug,
            "provisional": provisional, "forecaster_candidates": fc, "cells": n_cells,
            "scv_val": scv_val(scenes)}


def scv_val(scenes) -> dict:
    """Sampled CV's val best-of-20 ADE / FDE per scene as chosen (results/baselines/mc.json)."""
    d = json.loads((RESULTS / "baselines" / "mc.json").read_text())["scv_spreads"]
    return {s: (d[s]["ade"], d[s]["fde"]) for s in scenes if s in d}


METRIC_COLS = (("ade", "ADE"), ("fde", "FDE"), ("joint_ade", "joint ADE"),
               ("joint_fde", "joint FDE"), ("mean_ade", "K=1 ADE"), ("mean_fde", "K=1 FDE"),
               ("kde_nll", "KDE-NLL"), ("col1", "Col-I"), ("col2", "Col-II"),
               ("miss_rate", "miss"))
ALL_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")


def set_metrics(root=RESULTS / "runs", backbone: str = "rb", seeds=SCREEN_SEEDS) -> dict:
    """``{scene: {metric: mean over seeds}, "avg": ..., "seeds": [...]}`` of a backbone's
    sample sets on the test splits (``sample_set.json``), over the seeds with a set on every
    scene (empty when none has all five)."""
    per: dict = {sc: {} for sc in ALL_SCENES}
    for sc in ALL_SCENES:
        for sd in seeds:
            f = folder_of(backbone, sc, sd, root) / SET_JSON
            if f.is_file():
                per[sc][sd] = json.loads(f.read_text())["test"]
    full = [sd for sd in seeds if all(sd in per[sc] for sc in ALL_SCENES)]
    if not full:
        return {}
    out = {sc: {k: float(np.mean([per[sc][sd][k] for sd in full])) for k, _ in METRIC_COLS}
           for sc in ALL_SCENES}
    out["avg"] = {k: float(np.mean([out[sc][k] for sc in ALL_SCENES])) for k, _ in METRIC_COLS}
    out["seeds"] = full
    return out


def _metric_table(sets: dict) -> list[str]:
    base = json.loads((RESULTS / "baselines" / "mc.json").read_text())["models"]
    lines = ["| AVG over the five scenes | " + " | ".join(h for _, h in METRIC_COLS) + " |",
             "|---|" + "---|" * len(METRIC_COLS)]
    for key, label in (("scv", "sampled constant velocity"), ("cv", "constant velocity"),
                       ("social-stgcnn", "released Social-STGCNN")):
        a = base[key]["avg"]
        lines.append(f"| {label} | " + " | ".join(
            "-" if a.get(k) is None or (isinstance(a.get(k), float) and np.isnan(a[k]))
            else f"{a[k]:.3f}" for k, _ in METRIC_COLS) + " |")
    lines.append(f"| KAGT rb + learned sample set (seeds {', '.join(map(str, sets['seeds']))})"
                 " | " + " | ".join(f"{sets['avg'][k]:.3f}" for k, _ in METRIC_COLS) + " |")
    lines += ["", "Per scene, the learned sample set (mean over the same seeds):", "",
              "| scene | " + " | ".join(h for _, h in METRIC_COLS) + " |",
              "|---|" + "---|" * len(METRIC_COLS)]
    for sc in ALL_SCENES:
        lines.append(f"| {sc} | " + " | ".join(f"{sets[sc][k]:.3f}" for k, _ in METRIC_COLS)
                     + " |")
    return lines


def claims_lines(rows: list[dict]) -> list[str]:
    lines = ["| claim | ADE difference (m), 95% interval | FDE difference | verdict |",
             "|---|---|---|---|"]
    for r in rows:
        a, f = r["ade"], r["fde"]
        lines.append(f"| {r['claim']} | {a['diff']:+.3f} [{a['lo']:+.3f}, {a['hi']:+.3f}] | "
                     f"{f['diff']:+.3f} [{f['lo']:+.3f}, {f['hi']:+.3f}] | {r['verdict']} |")
    return lines


def render(sc: dict, claim_rows: list[dict] | None = None, final: list[str] = ()) -> str:
    """docs/forecaster.md from ``screen()`` (and ``claims()``, and the lines of the final
    comparison, ``kagt_repro.final.section``)."""
    lines = ["# Screening the forecaster (issue 32)", "",
             "Written by `python bin/forecast.py --report` from the committed runs; the rule is "
             "docs/decisions.md, \"A forecaster worth using\" (validation only). Mean over the "
             f"cells of eth, hotel and zara1 x seeds 0-2 ({sc['cells']} cells); best of 20, "
             "per agent, in m. Test numbers are shown, never used.", "",
             "| candidate | cells | val ADE | val FDE | test ADE | test FDE |",
             "|---|---|---|---|---|---|"]
    for name, s in sorted(sc["summary"].items(), key=lambda kv: kv[1]["val_ade"]):
        mark = "**" if name in (sc["augmentation"], sc["forecaster"],
                                sc.get("base_augmentation")) else ""
        lines.append(f"| {mark}{name}{mark} | {s['n']} | {s['val_ade']:.4f} | "
                     f"{s['val_fde']:.4f} | {s['test_ade']:.4f} | {s['test_fde']:.4f} |")
    sv = sc["scv_val"]
    if sv:
        lines += ["", "Sampled CV on the same val splits (its spreads chosen there): ADE "
                  f"{np.mean([v[0] for v in sv.values()]):.4f}, FDE "
                  f"{np.mean([v[1] for v in sv.values()]):.4f} (mean over "
                  f"{', '.join(sv)})."]
    lines += ["", f"- augmentation chosen (rule 2, mc at tau 1, among rb mc, rbaug mc and "
              f"rbrf mc): **{sc['augmentation']}**",
              f"- forecaster chosen (rule 3, among {', '.join(sc['forecaster_candidates'])}"
              f"{' and the set on the augmentation of rule 2' if not sc['augmentation'] else ''}"
              f"): **{sc['forecaster']}**",
              f"- the Base's augmentation (rule 2b, mc at tau 1, among "
              f"{', '.join(b + ' mc' for b in BASE_OPTIONS)}): **{sc.get('base_augmentation')}**"]
    if sc.get("provisional"):
        lines.append(f"- until rule 2 chooses: rule 3 among the three candidates that do not "
                     f"depend on it gives **{sc['provisional']}** (the named model `kagt_plus`"
                     "; provisional)")
    lines += ["", "`None` means a candidate still lacks cells (a candidate with no row here has "
              "none yet): no choice is made until every candidate has all nine.", ""]
    sets = set_metrics()
    if sets:
        lines += ["## Every metric on the test splits", "",
                  "The K = 20 samples of the learned set are deterministic (no sampling "
                  "variance); its K = 1 prediction is sample 0 (trained as the mean), its "
                  "KDE-NLL the KDE over its 20 samples, its Col-I the collision rate between "
                  "the same sample index of different pedestrians. The baselines are "
                  "`results/baselines/mc.json` (KDE-NLL from 1000 draws).", "",
                  *_metric_table(sets), ""]
    if claim_rows:
        lines += ["## Claims (paired bootstrap over seeds 0-2 and pedestrians)", "",
                  "AVG over the five test scenes of the per-pedestrian best-of-20 difference "
                  "(negative: the first is better), as in docs/RESULTS.md, \"Claims with "
                  "uncertainty\"; the per-pedestrian files are `per_ped.npz` (KAGT, the "
                  "paper's sampler) and `sample_set_per_ped.npz` (the set) of each run.", "",
                  *claims_lines(claim_rows), ""]
    return "\n".join([*lines, *final])
