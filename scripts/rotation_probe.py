"""How much a named model's forecasts depend on the orientation of the scene (issue 54):
every val window rotated about its origin (0, 90, 180, 270 degrees), forecast by ``Predictor``,
scored against the rotated truth (per-agent best of 20; ADE does not change under a rotation
of both, so any change is the model's).

    python scripts/rotation_probe.py [--models kagt_plus,kagt,base,social-stgcnn]
        [--scenes eth,hotel,univ,zara1,zara2,all] [--json results/rotation/val.json]

``NAME:S`` is scored on S's val split; ``NAME:all`` (trained on all five scenes) on the
pooled val split of the bundled ``eth_ucy`` scene. No test split is read.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES, DataConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.predict import Predictor
from kagt_jax.evaluation.probes import rotation, score_predictor
from kagt_jax.pretrained import ALL, ALL_SCENE
from kagt_jax.provenance import provenance
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import load_sample_set

ANGLES = (0, 90, 180, 270)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="kagt_plus,kagt,base,social-stgcnn")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--runs", nargs="*", default=[],
                    help="run folders instead (with their learned set where they have one), "
                         "each on its own scene's val split")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows: dict = {}
    cells = [(f, None) for f in a.runs] or [(n, sc) for n in a.models.split(",")
                                            for sc in a.scenes.split(",")]
    for name, scene in cells:
        t0 = time.time()
        if scene is None:  # a run folder
            p = Predictor.from_run(name, sample_set=load_sample_set(name))
            scene, name = load_run_variables(name)[0].scene, Path(name).name
        else:
            p = Predictor.from_spec(f"{name}:{scene}")
        split = load_split(ALL_SCENE if scene == ALL else scene, "val", DataConfig())
        r = {str(d): score_predictor(p, split, rotation(d)) for d in ANGLES}
        base = r["0"][0]
        r["worst_change"] = max(abs(v[0] / base - 1) for v in r.values())
        rows.setdefault(name, {})[scene] = r
        print(f"{name}:{scene} ({time.time() - t0:.0f} s): " + "; ".join(
            f"{d} deg {r[str(d)][0]:.4f}/{r[str(d)][1]:.4f}" for d in ANGLES)
            + f"; worst ADE change {100 * r['worst_change']:.1f}%", flush=True)
    for name, per in rows.items():
        worst = np.mean([v["worst_change"] for v in per.values()])
        print(f"{name}: mean worst ADE change {100 * worst:.1f}%")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"angles": list(ANGLES), "rows": rows,
                                            "provenance": provenance()}, indent=1) + "\n")


if __name__ == "__main__":
    main()
