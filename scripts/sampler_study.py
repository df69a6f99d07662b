#!/usr/bin/env python
"""Choose the coherent sampler's step-to-step correlation on the validation splits.

    python scripts/sampler_study.py [--coherences 0,0.5,0.8,0.9,0.95,1] [--samples 20]

For the released Social-STGCNN weights (each scene's held-out model), the per-agent
best-of-K ADE/FDE averaged over the five *validation* splits for mc, qmc and coherent at each
coherence. The default of ``kagt_repro.results.OTHER_SAMPLERS`` is the coherence with the
lowest validation ADE. Test splits are never read.
"""

from __future__ import annotations

import argparse
import sys


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--coherences", default="0,0.5,0.8,0.9,0.95,1")
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    from kagt_jax.runtime import configure

    configure()
    from kagt_jax.config import SCENES
    from kagt_jax.evaluation.evaluate import evaluate
    from kagt_jax.model.weights import released_source

    _, src = released_source("social-stgcnn")
    rows = [("mc", {}), ("qmc", {})]
    rows += [("coherent", {"coherence": float(c)}) for c in a.coherences.split(",")]
    print(f"validation splits, released weights, best of {a.samples}, AVG over {len(SCENES)}")
    print(f"{'sampler':<22} {'ADE':>7} {'FDE':>7}")
    best = None
    for name, kw in rows:
        r = evaluate({"m": src}, SCENES, a.samples, a.seed, split="val", sampler=name, **kw)
        avg = r["models"]["m"]["avg"]
        label = name + (f" {kw['coherence']:g}" if kw else "")
        print(f"{label:<22} {avg['ade']:>7.4f} {avg['fde']:>7.4f}")
        if name == "coherent" and (best is None or avg["ade"] < best[1]):
            best = (kw["coherence"], avg["ade"])
    print(f"lowest validation ADE: coherence {best[0]:g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
