#!/usr/bin/env python
"""The run queue's backends side by side, and what a study would take on a cluster.

    python bench/backends.py [--runs 4] [--epochs 5] [--workers 2] [--json PATH]
    python bench/backends.py --estimate-only          # only the cluster estimate

Part 1 trains the same smoke study (``--runs`` eth base specs, seeds 0.., ``--epochs`` epochs
on a subset) through the local queue and through a Ray instance started on this machine
with ``--workers`` CPUs (``kagt_jax.training.backends``), each from an empty folder, and
prints per backend: the wall time of the whole study, the mean run time as the queue saw it
(start to exit: process start, JAX import, data, compilation, training), the mean training
time inside the runs (their ``metrics.jsonl`` epoch times) and the overhead per run (queue
time minus training time). Ray's start-up (``ray.init``) is listed on its own. It also
checks that both backends gave identical losses.

Part 2 estimates the wall time of the 105-run study (Tables 1-4) on N nodes of M cores from
the per-run training times of the committed runs (``results/runs/*/metrics.jsonl``, the sum
of their epoch times, measured two at a time on the 2-core dev box) plus the measured
overhead per run: runs are handed out longest first to the next free core (list
scheduling), one run per core, as the Ray backend does. It assumes a core of the cluster is
as fast as one of the dev box's and that the shared file system keeps up.
"""

from __future__ import annotations

import argparse
import heapq
import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

from kagt_jax.config import Config
from kagt_jax.training.queue import RunSpec, run_queue

REPO = Path(__file__).resolve().parent.parent


def _epochs(run: Path) -> list[dict]:
    return [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x]


def _losses(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in ("windows_per_s", "epoch_s")}
            for r in _epochs(run)]


def one_backend(name: str, specs, workers: int) -> dict:
    root = Path(tempfile.mkdtemp(prefix=f"kagt-bench-{name}-"))
    times: dict[str, float] = {}

    def log(m: str):
        if m.startswith("done "):
            parts = m.split()
            times[parts[1]] = float(parts[3])

    t_init = 0.0
    backend = name
    if name == "ray":
        from kagt_jax.training.backends import RayBackend, start_local_ray

        t0 = time.perf_counter()
        start_local_ray(workers)
        t_init = time.perf_counter() - t0
        backend = RayBackend(workers=workers)
    t0 = time.perf_counter()
    st = run_queue(specs, root, None, workers=workers, log=log, poll_s=0.2,
                   table_every_s=None, backend=backend)
    wall = time.perf_counter() - t0
    if name == "ray":
        import ray

        ray.shutdown()
    assert set(st.values()) == {"done"}, st
    train = {s.name: sum(r["epoch_s"] for r in _epochs(root / s.name)) for s in specs}
    losses = {s.name: _losses(root / s.name) for s in specs}
    shutil.rmtree(root)
    n = len(specs)
    return {"backend": name, "wall_s": wall, "init_s": t_init,
            "run_s": sum(times.values()) / n, "train_s": sum(train.values()) / n,
            "overhead_s": sum(times[k] - train[k] for k in times) / n, "losses": losses}


def committed_run_seconds(results=REPO / "results" / "runs") -> list[float]:
    """Training seconds of each committed 250-epoch study run (sum of its epoch times)."""
    out = []
    for f in sorted(Path(results).glob("*-s[0-9]")):  # the study's runs (no tag)
        m = f / "metrics.jsonl"
        if m.is_file():
            rows = _epochs(f)
            if len(rows) == 250:
                out.append(sum(r["epoch_s"] for r in rows))
    return out


def list_schedule(durations, slots: int) -> float:
    """Makespan of handing ``durations`` out longest first to ``slots`` cores."""
    free = [0.0] * slots
    for d in sorted(durations, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--overhead", type=float, default=None,
                   help="overhead per run for the estimate (default: measured, Ray's)")
    p.add_argument("--estimate-only", action="store_true")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    print(f"machine: {platform.machine()}, {platform.node()}; {a.workers} worker(s)")
    rows = []
    if not a.estimate_only:
        cfg = Config(scene="eth").replace(
            model={"variant": "base"}, data={"buckets": (16, 64)},
            train={"epochs": a.epochs, "max_train_windows": 256, "batch_size": 64,
                   "alpha": 0.0})
        specs = [RunSpec(cfg, seed=s) for s in range(a.runs)]
        rows = [one_backend(b, specs, a.workers) for b in ("local", "ray")]
        same = rows[0]["losses"] == rows[1]["losses"]
        print(f"\n{a.runs} smoke runs (eth base, {a.epochs} epochs, 256 windows), "
              f"{a.workers} at a time")
        print(f"{'backend':<8} {'wall s':>8} {'start-up s':>10} {'run s':>7} {'train s':>8} "
              f"{'overhead/run s':>15}")
        for r in rows:
            print(f"{r['backend']:<8} {r['wall_s']:8.1f} {r['init_s']:10.1f} {r['run_s']:7.1f} "
                  f"{r['train_s']:8.1f} {r['overhead_s']:15.1f}")
        print(f"identical losses on both backends: {same}")
        if not same:
            return 1
    secs = committed_run_seconds()
    over = a.overhead if a.overhead is not None else (rows[1]["overhead_s"] if rows else 30.0)
    print(f"\nestimate: the 105-run study from {len(secs)} committed runs' training times "
          f"(mean {sum(secs) / max(len(secs), 1) / 60:.1f} min) + {over:.0f} s per run")
    if len(secs) < 2:
        print("too few committed runs for an estimate")
        return 0
    runs = [secs[i % len(secs)] + over for i in range(105)]
    cores = (2, 8, 16, 32, 64)
    print(f"{'nodes':>5} " + " ".join(f"{f'{m} cores':>9}" for m in cores))
    est = {}
    for n in (1, 2, 4, 8):
        hours = [list_schedule(runs, n * m) / 3600 for m in cores]
        est[n] = hours
        print(f"{n:>5} " + " ".join(f"{h:8.2f}h" for h in hours))
    if a.json:
        Path(a.json).write_text(json.dumps(
            {"machine": platform.node(), "rows": [{k: v for k, v in r.items() if k != "losses"}
                                                  for r in rows],
             "estimate_hours": est, "cores": cores, "overhead_s": over}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
