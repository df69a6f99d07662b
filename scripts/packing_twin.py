#!/usr/bin/env python
"""One full KAGT run with packed rows against its committed twin (issue 34, item 5).

    python scripts/packing_twin.py [--runs-root runs] [--out results/packing_twin]
    python scripts/packing_twin.py --devices 2 --out results/devices_twin
    python scripts/packing_twin.py --summary-only

The twin is ``results/runs/hotel-st_graph-a0.3-s0-rb_tables`` (Table 1's KAGT, hotel, seed
0, trained at 5507ed6 with bucketed micro-batches). Its ``config.json`` is trained again at
the current commit twice, one run per core: with ``train.packing = "rows"`` (name tag
``rb_rows``) and with ``"buckets"`` (``rb_buckets``: the same trainer as the twin on this
machine and commit, so the comparison has a floor: how far a rerun of the very same
trainer lands from the twin once float rounding differs). Both are exported with their test
result to ``--out`` (not ``results/runs``: they belong to no table). The summary
(``--out/summary.json``, printed as a table) puts them beside the twin and the spread of the
committed seeds 0-4 of the same configuration: best validation NLL, its epoch, test ADE /
FDE (best of 20), median epoch time (with validation; the machine differs from the twin's).
Resumable: finished runs are skipped, an interrupted one resumes from its checkpoint.
Run it from a ``git worktree`` at a fixed commit so that nothing changes under the runs.

``--devices 2``: instead, one packed run on two CPU devices (``bin/train.py``'s default
on two cores, tag ``rb_rows_dev2``), trained in this process on both cores, exported and
summarised the same way.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from kagt_jax.config import load_json_config
from kagt_jax.provenance import cpu_label, provenance
from kagt_jax.runtime import configure
from kagt_jax.training.queue import RunSpec, run_queue
from kagt_repro.results import export_run

REPO = Path(__file__).resolve().parent.parent
TWIN = "hotel-st_graph-a0.3-s0-rb_tables"
SEEDS = [f"hotel-st_graph-a0.3-s{s}-rb_tables" for s in range(5)]
TAGS = {"rows": "rb_rows", "buckets": "rb_buckets"}


def specs(results: Path, devices: int = 1) -> list[RunSpec]:
    cfg = load_json_config(results / TWIN / "config.json")
    if devices > 1:
        return [RunSpec(cfg.replace(train={"packing": "rows"}), tag=f"rb_rows_dev{devices}")]
    return [RunSpec(cfg.replace(train={"packing": p}), tag=t) for p, t in TAGS.items()]


def train_on_devices(spec: RunSpec, runs_root: Path, out: Path, devices: int) -> None:
    """One run on ``devices`` CPU devices in this process (resumed if started), exported."""
    from kagt_jax.training.loop import train

    if (out / spec.name / "result.json").is_file():
        return
    work = Path(runs_root) / spec.name
    resume = (work / "checkpoints").is_dir()
    train(spec.cfg(), work, resume=resume, devices=devices)
    export_run(work, out, spec.tag)


def row(folder: Path) -> dict:
    res = json.loads((folder / "result.json").read_text())
    best = json.loads((folder / "best.json").read_text())
    hist = [json.loads(x) for x in (folder / "metrics.jsonl").read_text().splitlines() if x]
    return {"best_val": best["val_loss"], "best_epoch": best["epoch"], "ade": res["ade"],
            "fde": res["fde"], "commit": res.get("commit"),
            "epoch_s": statistics.median(h["epoch_s"] for h in hist[1:])}


def summary(results: Path, out: Path, devices: int = 1) -> dict:
    s = {"twin": {TWIN: row(results / TWIN)},
         "seeds": {n: row(results / n) for n in SEEDS if (results / n).is_dir()},
         "new": {}}
    for sp in specs(results, devices):
        if (out / sp.name / "result.json").is_file():
            s["new"][sp.name] = row(out / sp.name)
    seeds = list(s["seeds"].values())
    s["seed_spread"] = {k: {"min": min(r[k] for r in seeds), "max": max(r[k] for r in seeds),
                            "mean": statistics.mean(r[k] for r in seeds),
                            "sd": statistics.stdev(r[k] for r in seeds)}
                        for k in ("best_val", "ade", "fde")}
    s["cpu"] = cpu_label()
    s["provenance"] = provenance()
    return s


def show(s: dict) -> None:
    print(f"{'run':<40}{'commit':>9}{'best val':>10}{'epoch':>7}{'ADE':>7}{'FDE':>7}"
          f"{'epoch s':>9}")
    for group in ("twin", "new", "seeds"):
        for n, r in s[group].items():
            print(f"{n:<40}{r['commit'] or '?':>9}{r['best_val']:>10.3f}{r['best_epoch']:>7}"
                  f"{r['ade']:>7.3f}{r['fde']:>7.3f}{r['epoch_s']:>9.2f}")
    for k, v in s["seed_spread"].items():
        print(f"seeds 0-4 {k}: {v['min']:.3f} .. {v['max']:.3f} (mean {v['mean']:.3f}, "
              f"sd {v['sd']:.3f})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=str(REPO / "results" / "runs"))
    p.add_argument("--runs-root", default="runs")
    p.add_argument("--out", default=str(REPO / "results" / "packing_twin"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--devices", type=int, default=1,
                   help="2: one packed run on two CPU devices instead (this process)")
    p.add_argument("--summary-only", action="store_true")
    a = p.parse_args()
    results, out = Path(a.results), Path(a.out)
    if a.devices > 1 and not a.summary_only:
        configure(devices=a.devices)
        for sp in specs(results, a.devices):
            train_on_devices(sp, Path(a.runs_root), out, a.devices)
    elif not a.summary_only:
        st = run_queue(specs(results), a.runs_root, out, a.workers, export=export_run)
        if any(v != "done" for v in st.values()):
            raise SystemExit(f"not every run finished: {st}")
    s = summary(results, out, a.devices)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
    show(s)


if __name__ == "__main__":
    main()
