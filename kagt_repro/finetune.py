"""Issue 49, a direction: the KAGT encoder fine-tuned end to end with the learned set
(``kagt_jax.training.set_finetune``), screened on validation (docs/decisions.md, "The
encoder fine-tuned with the set").

A cell is a committed KAGT rb run with its served set (``results/runs/<scene>-st_graph-
a0.3-s<seed>-rb_tables``: ``best.npz`` and ``sample_set.*``); a candidate is a
``FinetuneConfig``. ``screen_cell`` fine-tunes one candidate on one cell and writes
``results/finetune/screen/<scene>-s<seed>-<label>.json`` (the val curve, the chosen epoch,
and the test numbers of that epoch, shown, never used); ``weights=True`` also keeps the
fine-tuned pair as a servable folder under ``results/finetune/runs/``. ``screen_table``
renders what is there; ``choose`` applies the rule.
"""

from __future__ import annotations

import json
from pathlib import Path

from kagt_jax.config import REPO_ROOT, run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import load_sample_set
from kagt_jax.training.set_finetune import FinetuneConfig, finetune_set, save_finetuned

OUT = REPO_ROOT / "results" / "finetune"
RUNS = REPO_ROOT / "results" / "runs"
SCREEN_CELLS = (("eth", 0), ("hotel", 0), ("zara1", 0))  # the set search's cells
MARGIN_M = 0.005  # val ADE + FDE a candidate must gain over the frozen set and the control
# The screened candidates (written before their runs): "control" trains the head alone on
# the same batches and schedule, so that a gain of the others is the encoder's, not more
# epochs of the head.
CANDIDATES = {
    "control": FinetuneConfig(lr_backbone=0.0),
    "ft1e-4": FinetuneConfig(lr_backbone=1e-4),
    "ft3e-4": FinetuneConfig(lr_backbone=3e-4),
    "ft1e-3": FinetuneConfig(lr_backbone=1e-3, lr_head=1e-4),
    # added 2026-12-25 (the same rule, written before its runs): backbone and head from
    # scratch on the set objective alone, Adam 1e-3 both, 30 epochs
    "scratch": FinetuneConfig(init="scratch", epochs=30, lr_backbone=1e-3, lr_head=1e-3),
    # added after scratch's ETH and HOTEL cells (still improving at epoch 30; the same rule):
    # the same from scratch, 100 epochs
    "scratch100": FinetuneConfig(init="scratch", epochs=100, lr_backbone=1e-3, lr_head=1e-3),
}


def run_folder(scene: str, seed: int, runs=RUNS) -> Path:
    return Path(runs) / f"{scene}-st_graph-a0.3-s{seed}-rb_tables"


def cell_path(scene: str, seed: int, label: str, out: Path = OUT) -> Path:
    return Path(out) / "screen" / f"{scene}-s{seed}-{label}.json"


def screen_cell(scene: str, seed: int, label: str, ft: FinetuneConfig | None = None,
                out: Path = OUT, runs=RUNS, weights: bool = False, data_root=None,
                log=print) -> dict:
    """Fine-tune candidate ``label`` on one cell (see the module docstring); a cell whose
    file exists is read, not run again."""
    from kagt_repro.forecaster import _test

    path = cell_path(scene, seed, label, out)
    if path.is_file():
        return json.loads(path.read_text())
    ft = ft or CANDIDATES[label]
    folder = run_folder(scene, seed, runs)
    cfg, variables = load_run_variables(folder)
    set_vars, set_cfg = load_sample_set(folder)
    data_cfg = run_data_config(cfg)
    train = load_split(cfg.scene, "train", data_cfg, data_root)
    val = load_split(cfg.scene, "val", data_cfg, data_root)
    log(f"{scene} s{seed} {label}: {train.num_windows} training, {val.num_windows} val windows")
    v2, s2, rep = finetune_set(cfg, variables, set_vars, set_cfg, ft, train, val, log=log)
    test = _test(SampleSetSource((cfg.model, v2), (s2, set_cfg)), cfg, data_root)
    rec = {"scene": scene, "seed": seed, "label": label, **rep, "test": test,
           "commit": loaded_commit(), "run": folder.name}
    if weights:
        save_finetuned(Path(out) / "runs" / f"{folder.name}-{label}", folder, v2, s2, rep,
                       {"test": test, "commit": rec["commit"]})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1) + "\n")
    log(f"{scene} s{seed} {label}: epoch {rep['best_epoch']}, val {rep['val_ade']:.4f} / "
        f"{rep['val_fde']:.4f} (start {rep['start']['val_ade']:.4f} / "
        f"{rep['start']['val_fde']:.4f}); test {test['ade']:.4f} / {test['fde']:.4f}")
    return rec


def _cells(out: Path = OUT) -> dict:
    got: dict = {}
    for p in sorted((Path(out) / "screen").glob("*.json")):
        r = json.loads(p.read_text())
        got.setdefault(r["label"], {})[(r["scene"], r["seed"])] = r
    return got


def choose(out: Path = OUT, cells=SCREEN_CELLS) -> dict:
    """The rule (docs/decisions.md): over ``cells``, the mean val ADE + FDE of each candidate
    at its chosen epoch; the lowest is chosen if it beats both the frozen set (each cell's
    epoch 0) and ``control`` by ``MARGIN_M``; else the frozen set stays."""
    got = _cells(out)
    complete = {lab: rs for lab, rs in got.items() if all(c in rs for c in cells)}
    if "control" not in complete:
        return {"complete": sorted(complete), "chosen": None, "reason": "control not run"}

    def score(rs, start=False):
        pick = (lambda r: r["start"]) if start else (lambda r: r)
        return sum(pick(rs[c])["val_ade"] + pick(rs[c])["val_fde"] for c in cells) / len(cells)

    frozen = score(complete["control"], start=True)
    scores = {lab: score(rs) for lab, rs in complete.items()}
    best = min((lab for lab in scores if lab != "control"), key=scores.get, default=None)
    ok = best is not None and scores[best] <= min(frozen, scores["control"]) - MARGIN_M
    return {"frozen": frozen, "scores": scores, "best": best,
            "chosen": best if ok else "frozen", "complete": sorted(complete)}


def screen_table(out: Path = OUT) -> str:
    """Markdown: per candidate and cell, val ADE / FDE (chosen epoch; the frozen start) and
    the test numbers of that epoch."""
    got = _cells(out)
    lines = ["| candidate | cell | lr backbone / head | epoch | val ADE / FDE | start val ADE / "
             "FDE | test ADE / FDE | s |", "|---|---|---|---|---|---|---|---|"]
    for lab in sorted(got):
        for (sc, sd), r in sorted(got[lab].items()):
            ft = r["finetune"]
            lines.append(
                f"| {lab} | {sc} s{sd} | {ft['lr_backbone']:g} / {ft['lr_head']:g} | "
                f"{r['best_epoch']} | {r['val_ade']:.4f} / {r['val_fde']:.4f} | "
                f"{r['start']['val_ade']:.4f} / {r['start']['val_fde']:.4f} | "
                f"{r['test']['ade']:.4f} / {r['test']['fde']:.4f} | {r['seconds']:.0f} |")
    c = choose(out)
    if c.get("scores"):
        lines += ["", "Mean val ADE + FDE over the cells: frozen set "
                  f"{c['frozen']:.4f}; " + ", ".join(f"{k} {v:.4f}" for k, v in
                                                       sorted(c["scores"].items()))
                  + f". Chosen by the rule: **{c['chosen']}**."]
    return "\n".join(lines)


__all__ = ["CANDIDATES", "MARGIN_M", "OUT", "SCREEN_CELLS", "choose", "screen_cell",
           "screen_table"]
