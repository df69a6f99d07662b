"""A ``Predictor`` scored as it is deployed, on a split whose windows a probe changes first
(a shorter history, a rotated scene): ``score_predictor(p, split, change)`` ->
per-agent best-of-K ADE / FDE. The measurements of scripts/short_histories.py and
scripts/rotation_probe.py use it; the evaluation proper is ``evaluate``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from kagt_jax.config import DataConfig
from kagt_jax.data import eval_plan, make_batch


def crossing_crowd(n: int, seed: int = 0) -> np.ndarray:
    """``[n, 8, 2]`` observed tracks of walkers crossing a 12 m square in random directions at
    1.0-1.6 m/s (0.4 s steps): the synthetic crowd the latency benchmarks time
    (bench/pairing_latency.py, bench/forecaster_cost.py)."""
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    v = rng.uniform(0.4, 0.65, n)[:, None] * np.stack([np.cos(th), np.sin(th)], -1)
    p0 = rng.uniform(-6, 6, size=(n, 2))
    return p0[:, None] + np.arange(-7, 1)[None, :, None] * v[:, None]


def rotation(degrees: float) -> Callable:
    """A ``change`` that rotates every window about its origin by ``degrees``."""
    t = np.deg2rad(degrees)
    m = np.array([[np.cos(t), np.sin(t)], [-np.sin(t), np.cos(t)]])  # x @ m

    def change(obs, fut):
        return obs @ m, fut @ m

    return change


def score_predictor(p, split, change: Callable | None = None, samples: int = 20,
                    batch: int = 256) -> tuple[float, float]:
    """Per-agent best-of-``samples`` ADE / FDE of ``p.predict_batch`` over ``split``'s
    windows; ``change(obs [B, N, 8, 2], fut [B, N, 12, 2]) -> (obs, fut)`` first (float64,
    positions relative to each window's origin; padded slots are zeroed after it)."""
    ade, fde = [], []
    for idx, n_pad in eval_plan(split, DataConfig().eval_buckets, batch, cap=False):
        b = make_batch(split, idx, n_pad)
        pos, mask = np.asarray(b.pos, np.float64), np.asarray(b.mask)
        obs, fut = pos[:, :8].transpose(0, 2, 1, 3), pos[:, 8:].transpose(0, 2, 1, 3)
        if change is not None:
            obs, fut = change(obs, fut)
        obs = np.where(mask[:, :, None, None] > 0, obs, 0.0)
        out = p.predict_batch(obs, mask, samples, window_ids=np.asarray(idx))
        d = np.sqrt(((out.samples - fut[:, None]) ** 2).sum(-1))  # [B, K, N, 12]
        real = mask > 0
        ade.append(d.mean(-1).min(1)[real])
        fde.append(d[..., -1].min(1)[real])
    return float(np.concatenate(ade).mean()), float(np.concatenate(fde).mean())


__all__ = ["rotation", "score_predictor"]
