#!/usr/bin/env python
"""Test error by observed walking speed, against the speeds the models were trained on.

    python scripts/speed_shift.py [--scene eth] [--runs results/runs/eth-*] [--samples 20]

The ETH test split holds faster walkers than the four scenes a leave-one-out ETH model trains
on. For each committed run of the scene, this prints per-agent best-of-K ADE and the mean
predicted spread (sigma, metres per step) of the test pedestrians in four speed bins cut at
the 50th / 90th / 99th percentiles of the training split's observed speeds (mean
displacement per 0.4 s step over the 8 observed frames, metres). Rows are the mean over the
runs of one configuration (base, st_graph-a0.3, ...), with the worst run beside it. Uses the
evaluation's own batches and sampling key (``evaluate_split``, ``scene_key(0, scene)``), so
each row's total equals the run's committed ``result.json`` ADE (mc sampler).
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np  # noqa: E402

from kagt_jax.data import Split, load_split  # noqa: E402
from kagt_jax.data.batching import eval_plan, make_batch  # noqa: E402
from kagt_jax.evaluation.evaluate import evaluate_split, scene_key  # noqa: E402
from kagt_jax.evaluation.metrics import gather_real  # noqa: E402
from kagt_jax.model.network import TrajectoryModel, gaussian_params  # noqa: E402
from kagt_jax.training.rundir import load_run_variables  # noqa: E402
from kagt_repro.paper import config_of  # noqa: E402


def observed_speed(split: Split, buckets, obs_len: int = 8, out=None) -> dict:
    """Per real pedestrian, in ``evaluate_split``'s order: ``speed`` (mean observed step,
    metres), and ``sigma`` (mean predicted spread over steps and axes) when ``out`` is a
    ``(model, variables)`` pair."""
    acc: dict = {}
    for idx, n_pad in eval_plan(split, buckets, 2048, cap=False):
        b = make_batch(split, idx, n_pad)
        rel = np.asarray(b.rel)[:, 1:obs_len]  # [B, T-1, N, 2]; frame 0's displacement is 0
        res = {"speed": np.linalg.norm(rel, axis=-1).mean(axis=1)}  # [B, N]
        if out is not None:
            model, variables = out
            o = model.apply(variables, b.rel[:, :obs_len], b.mask, train=False)
            _, sigma, _ = gaussian_params(np.asarray(o))
            res["sigma"] = sigma.mean(axis=(1, 3))
        gather_real(res, b.mask, acc)
    return {k: np.concatenate(v) for k, v in acc.items()}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--scene", default="eth")
    p.add_argument("--runs", nargs="*", default=None, help="run folders (default: committed)")
    p.add_argument("--samples", type=int, default=20)
    a = p.parse_args()
    root = Path(__file__).resolve().parent.parent
    runs = [Path(r) for r in a.runs] if a.runs else sorted(
        d for d in (root / "results" / "runs").glob(f"{a.scene}-*") if config_of(d.name))
    if not runs:
        sys.exit(f"no runs for scene {a.scene!r}")
    cfg0, _ = load_run_variables(runs[0])
    train = observed_speed(load_split(a.scene, "train", cfg0.data), cfg0.data.eval_buckets)
    cuts = np.percentile(train["speed"], [50, 90, 99])
    test = load_split(a.scene, "test", cfg0.data)
    speed = observed_speed(test, cfg0.data.eval_buckets)["speed"]
    bins = np.digitize(speed, cuts)
    names = [f"<= {cuts[0]:.2f}", f"{cuts[0]:.2f}-{cuts[1]:.2f}", f"{cuts[1]:.2f}-{cuts[2]:.2f}",
             f"> {cuts[2]:.2f}"]
    train_bins = np.digitize(train["speed"], cuts)
    by_cfg: dict = defaultdict(list)
    for run in runs:
        cfg, variables = load_run_variables(run)
        per = evaluate_split((cfg.model, variables), test, a.samples, scene_key(0, a.scene),
                             cfg.data, scene=a.scene)
        sig = observed_speed(test, cfg.data.eval_buckets, cfg.data.obs_len,
                             (TrajectoryModel(cfg.model), variables))["sigma"]
        by_cfg[config_of(run.name) or run.name].append((run.name, per["ade"], sig))
    print(f"scene {a.scene}: {len(speed)} test pedestrians; machine-independent (no timing)")
    print("observed speed bins (m per 0.4 s step) cut at the training split's p50/p90/p99")
    head = "| configuration | runs | all |" + "".join(f" {n} |" for n in names)
    print(head)
    print("|" + "---|" * (3 + len(names)))
    share = "| test share (train share) | | 100% |" + "".join(
        f" {np.mean(bins == i) * 100:.0f}% ({np.mean(train_bins == i) * 100:.0f}%) |"
        for i in range(len(names)))
    print(share)
    for name, lst in by_cfg.items():
        for what, col in (("ADE", 1), ("sigma", 2)):
            cells = []
            for i in [None] + list(range(len(names))):
                sel = np.ones_like(bins, bool) if i is None else bins == i
                vals = [float(r[col][sel].mean()) if sel.any() else float("nan") for r in lst]
                cells.append(f"{np.mean(vals):.2f} (worst {max(vals):.2f})")
            print(f"| {name} {what} | {len(lst)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
