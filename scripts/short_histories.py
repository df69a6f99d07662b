"""How to fill a newcomer's missing history (issue 54), measured on the validation splits:
each pedestrian of each val window seen only at its last ``k`` observed steps, the rest filled
by each rule of ``kagt_jax.evaluation.histories.PADDINGS``, forecast by ``Predictor``; per-agent
best-of-20 ADE / FDE against the same windows' futures (``k = 8``: the full history).

    python scripts/short_histories.py [--models kagt_plus,kagt] [--scenes eth,...] \\
        [--seen 2,4,8] [--json results/short_histories.json]

The model of scene S is ``NAME:S`` (trained without S), scored on S's val split (its own
validation data: no test split is read).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES, DataConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.histories import PADDINGS
from kagt_jax.evaluation.predict import Predictor
from kagt_jax.evaluation.probes import score_predictor
from kagt_jax.provenance import provenance


def _fill(obs: np.ndarray, seen: int, pad: str) -> np.ndarray:
    """``obs [B, N, 8, 2]`` seen at the last ``seen`` steps only, filled by ``pad``."""
    L = obs.shape[2]
    if seen >= L:
        return obs
    out = obs.copy()
    out[:, :, :L - seen] = np.nan
    flat = out.reshape(-1, L, 2)
    first = L - seen
    for i in range(flat.shape[0]):
        flat[i] = PADDINGS[pad](flat[i], first)
    return flat.reshape(obs.shape)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", default="kagt_plus,kagt")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--seen", default="2,4,8")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    seen = [int(x) for x in a.seen.split(",")]
    rows = {}
    for name in a.models.split(","):
        for scene in a.scenes.split(","):
            t0 = time.time()
            p = Predictor.from_spec(f"{name}:{scene}")
            split = load_split(scene, "val", DataConfig())
            for k in seen:
                for pad in (PADDINGS if k < 8 else ["cv"]):
                    change = (lambda o, f, k=k, pad=pad: (_fill(o, k, pad), f))
                    rows.setdefault(name, {}).setdefault(f"{k}/{pad}", {})[scene] = \
                        score_predictor(p, split, change)
            print(f"{name}:{scene} {time.time() - t0:.0f} s: " + "; ".join(
                f"{c} {v[scene][0]:.4f}/{v[scene][1]:.4f}" for c, v in rows[name].items()),
                flush=True)
    for name, per in rows.items():
        print(f"{name} AVG over {a.scenes}: " + "; ".join(
            f"{c} {np.mean([x[0] for x in v.values()]):.4f}/"
            f"{np.mean([x[1] for x in v.values()]):.4f}" for c, v in per.items()))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"rows": rows, "provenance": provenance()},
                                           indent=1) + "\n")


if __name__ == "__main__":
    main()
