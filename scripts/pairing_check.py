"""The pairing across pedestrians (``kagt_jax.model.pairing``) against an earlier commit's
code, on random crowds and on kagt_plus's paired evaluation of the five test splits.

    python scripts/pairing_check.py [--against c48fd59] [--no-scenes]

The earlier ``kagt_jax/model/sample_set.py`` (where ``assign_indices`` lived until 35b4ec6)
is read with ``git show`` and loaded beside today's package. Random crowds (N 2-64, dense
and sparse, a window with padded pedestrians, the full pairing and the nearest 3): the
samples of every real pedestrian must be equal bit for bit (a padded one now keeps its
order). The five scenes: every metric of ``bin/eval.py``'s defaults (Col-I and the joint
errors among them) with the earlier pairing swapped in and with today's, equal (NaN where
NaN). Exits 1 on any difference.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def earlier_assign(commit: str):
    """``assign_indices`` of ``commit``'s ``kagt_jax/model/sample_set.py``."""
    src = subprocess.run(["git", "show", f"{commit}:kagt_jax/model/sample_set.py"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / "earlier_sample_set.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("earlier_sample_set", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.assign_indices


def crowds(old, new) -> int:
    bad = 0
    K, T, B = 20, 12, 3
    for n in (2, 5, 17, 40, 64):
        for spread in (0.3, 1.0, 3.0):
            k1, k2 = jax.random.split(jax.random.PRNGKey(n * 7 + int(spread * 10)))
            start = jax.random.uniform(k1, (1, B, 1, n, 2), minval=0.0,
                                       maxval=n ** 0.5 * spread)
            smp = start + jnp.cumsum(jax.random.normal(k2, (K, B, T, n, 2)) * 0.2, axis=2)
            mask = jnp.ones((B, n)).at[1, n // 2:].set(0.0)
            real = np.asarray(mask) > 0
            for near in (0, 3):
                a, b = (np.asarray(jax.jit(lambda s, m, f=f, q=near: f(s, m, near=q))(smp, mask))
                        .transpose(1, 3, 0, 2, 4)[real] for f in (old, new))
                same = np.array_equal(a, b)
                bad += not same
                print(f"crowd N={n:2d} spread={spread} near={near}: "
                      f"{'same' if same else 'DIFFERENT'}", flush=True)
    return bad


def scenes(old, new) -> int:
    import kagt_jax.model.sample_set as ss
    from kagt_jax.config import SCENES, run_data_config
    from kagt_jax.data import load_split
    from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split, scene_key
    from kagt_jax.evaluation.metrics import default_metrics
    from kagt_jax.evaluation.sources import pretrained_run, pretrained_sample_set
    from kagt_jax.training.rundir import load_run_variables

    bad = 0
    for scene in SCENES:
        run = pretrained_run("kagt_plus", scene)
        cfg, variables = load_run_variables(run)
        set_vars, set_cfg = pretrained_sample_set("kagt_plus", run)
        split = load_split(scene, "test", run_data_config(cfg))
        res, secs = {}, {}
        for name, fn in (("earlier", old), ("today", new)):
            ss.assign_indices = fn  # what sample_set calls
            src = SampleSetSource((cfg.model, variables), (set_vars, set_cfg))
            t0 = time.perf_counter()
            res[name] = evaluate_split(src, split, 20, scene_key(0, scene), scene=scene,
                                       metrics=default_metrics())
            secs[name] = time.perf_counter() - t0
        ss.assign_indices = new
        keys = sorted(k for k in res["today"] if not k.startswith("_"))
        diff = [k for k in keys if not np.array_equal(
            np.asarray(res["earlier"][k]), np.asarray(res["today"][k]), equal_nan=True)]
        bad += bool(diff)
        print(f"{scene}: {len(keys)} metrics " + ("equal" if not diff else f"DIFFER: {diff}")
              + f" (earlier {secs['earlier']:.1f} s, today {secs['today']:.1f} s, the earlier"
              " first: it compiles)", flush=True)
    return bad


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--against", default="c48fd59")
    p.add_argument("--no-scenes", action="store_true")
    a = p.parse_args(argv)
    from kagt_jax.model.pairing import assign_indices

    old = earlier_assign(a.against)
    bad = crowds(old, assign_indices)
    if not a.no_scenes:
        bad += scenes(old, assign_indices)
    print("all equal" if not bad else f"{bad} differences")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
