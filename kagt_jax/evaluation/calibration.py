"""Calibrated sampling: the spread scale ``tau`` (and the coherent sampler's ``coherence``)
chosen per trained run on that run's validation split.

The paper's protocol draws the K samples independently per step from the predicted
Gaussians as they are (``mc``, ``tau = 1``). Those Gaussians are over-dispersed (KDE-NLL 3.4
against sampled constant velocity's 1.3), and independent draws average out along a
trajectory, so best-of-K depends as much on how the samples are drawn as on the model. Here,
for one run: every predicted sigma is scaled by ``tau`` (``sampling.sample_displacements``)
and, for ``coherent``, the noise is an AR(1) across the steps with correlation
``coherence``; the grid point with the lowest per-agent best-of-K ADE on the **validation**
split is kept, exactly as the sampled-CV spreads are chosen (``tune_sampled_cv``). Test
splits are never looked at.

``Calibrated(source, choice)`` (defined in ``kagt_jax.evaluation.evaluate``) is an
evaluation source that scores a model with its chosen sampling: ``choice`` is
``{scene: {"sampler", "tau", "coherence"}}`` (what ``calibrate`` returns per sampler, as
stored in a run's ``result.json`` under ``"calibrated"``).
Calibrated rows are labelled so and never mixed into the paper's tables.
"""

from __future__ import annotations

from kagt_jax.evaluation.evaluate import Calibrated, evaluate_split
from kagt_jax.model.rng import stream

__all__ = ["COHERENCE_GRID", "COHERENT_TAU_GRID", "Calibrated", "TAU_GRID", "calibrate"]

TAU_GRID = (0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.15, 1.3, 1.5, 1.75, 2.0)
# Coherent draws want narrower spreads than independent ones (a sample no longer averages
# its noise out along the track): a smaller grid, 18 points (each a val evaluation).
COHERENCE_GRID = (0.7, 0.85, 1.0)
COHERENT_TAU_GRID = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def calibrate(model_cfg, variables, val_split, data_cfg=None, samples: int = 20, seed: int = 0,
              samplers=("mc", "coherent")) -> dict:
    """Choose the sampling of one trained model on ``val_split`` (its validation split).

    Returns ``{sampler: {"sampler", "tau", "coherence", "val_ade", "val_fde", "grid":
    [[tau, coherence, ade, fde], ...]}}``: for ``mc`` the best ``tau`` of ``TAU_GRID``; for
    ``coherent`` the best pair of ``COHERENT_TAU_GRID`` x ``COHERENCE_GRID``; by per-agent
    best-of-``samples`` ADE (ties: the first)."""
    key = stream(seed, "calibration")  # the test draw has a stream of its own
    out = {}
    for sampler in samplers:
        pairs = ([(t, 1.0) for t in TAU_GRID] if sampler != "coherent"
                 else [(t, c) for c in COHERENCE_GRID for t in COHERENT_TAU_GRID])
        grid = []
        for tau, coh in pairs:
            a = evaluate_split((model_cfg, variables), val_split, samples, key, data_cfg,
                               sampler=sampler, coherence=coh, tau=tau, metrics=())
            grid.append([tau, coh, float(a["ade"].mean()), float(a["fde"].mean())])
        best = min(grid, key=lambda r: r[2])
        out[sampler] = {"sampler": sampler, "tau": best[0], "coherence": best[1],
                        "val_ade": best[2], "val_fde": best[3], "grid": grid}
    return out
