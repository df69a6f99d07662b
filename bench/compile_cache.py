#!/usr/bin/env python
"""What the persistent compilation cache saves a small training run, and which changes of a
config make a new process compile again.

    python bench/compile_cache.py [--scene eth] [--json PATH]

Each case is one fresh Python process that trains a short run (``kagt_jax.training.loop.
train``) with ``configs/smoke.toml``'s shapes (batch 64, 192 windows, buckets 16/64) or one
change of them. All processes share one compilation cache, empty at the start, in the
order listed, so each time says what that process had to compile given the ones before it:

- ``cold``: the first run, nothing cached;
- ``same again``: the same config in a new process (all cached);
- ``epochs 3``: another epoch count (the programs do not depend on it);
- ``windows 160``, ``batch 32``: another window count (160 = 2 x 64 + a remainder batch of
  32) and another batch size (192 = 6 x 32, no remainder);
- ``alpha 0``: no MMD term (another loss program).

A last case, ``no cache``, trains the ``cold`` config again with the cache turned off: the
cost of compiling everything, measured after the machine has warmed its file caches.
This is why the test suite's small runs all take smoke.toml's shapes
(docs/decisions.md, "The test suite on two cores"). Wall time of each process, start to
exit, on whatever else the machine is doing: run it on an idle machine for the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

CASES = [  # (name, overrides of the smoke config, use the cache)
    ("cold", {}, True),
    ("same again", {}, True),
    ("epochs 3", {"train": {"epochs": 3}}, True),
    ("windows 160", {"train": {"max_train_windows": 160}}, True),
    ("batch 32", {"train": {"batch_size": 32}}, True),
    ("alpha 0", {"train": {"alpha": 0.0}}, True),
    ("no cache", {}, False),
]

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from kagt_jax.config import load_config
from kagt_jax.runtime import configure
from kagt_jax.training.loop import train
cache, smoke, scene, over, out = sys.argv[1:6]
configure(compile_cache=cache)
cfg = load_config(smoke).replace(scene=scene, **json.loads(over))
t1 = time.perf_counter()
hist = train(cfg, out, progress=False)["history"]
print(json.dumps({"import_s": t1 - t0, "train_s": time.perf_counter() - t1,
                  "epoch_s": [h["epoch_s"] for h in hist]}))
"""


def run_case(cache: str, scene: str, over: dict, work: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", CHILD, cache, str(REPO / "configs" / "smoke.toml"),
                        scene, json.dumps(over), str(work)],
                       capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"case failed (rc {r.returncode}):\n{r.stderr[-2000:]}")
    return {"wall_s": wall, **json.loads(r.stdout.strip().splitlines()[-1])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scene", default="eth")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    print(f"machine: {platform.machine()}, {platform.node()}, {os.cpu_count()} CPUs; "
          f"scene {a.scene}; configs/smoke.toml and one change per case")
    rows = []
    with tempfile.TemporaryDirectory(prefix="kagt-cc-") as tmp:
        tmp = Path(tmp)
        cache = tmp / "xla"
        for i, (name, over, cached) in enumerate(CASES):
            r = run_case(str(cache) if cached else "off", a.scene, over, tmp / f"run{i}")
            rows.append({"case": name, "overrides": over, "cache": cached, **r})
            print(f"  {name:<12} {r['wall_s']:6.1f} s", flush=True)
    print(f"\n{'case':<12} {'process s':>10} {'import s':>9} {'train() s':>10} "
          f"{'epochs s':>9}  change from smoke.toml")
    for r in rows:
        change = ", ".join(f"{k} {v}" for sec in r["overrides"].values() for k, v in sec.items())
        print(f"{r['case']:<12} {r['wall_s']:10.1f} {r['import_s']:9.1f} {r['train_s']:10.1f} "
              f"{sum(r['epoch_s']):9.1f}  {change or '-'}{'' if r['cache'] else ' (cache off)'}")
    if a.json:
        from kagt_jax.provenance import cpu_label

        Path(a.json).write_text(json.dumps({"machine": platform.machine(), "cpu": cpu_label(),
                                            "node": platform.node(), "rows": rows},
                                           indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
