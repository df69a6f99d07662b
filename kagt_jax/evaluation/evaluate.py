"""Evaluation over test splits: best-of-K (per-agent and joint), K = 1 mean, variances, tables.

A *source* is a baseline name (``"linear"``, ``"cv"``), a ``SampledCV`` (the sampled
constant-velocity baseline), a model ``(ModelConfig, variables)`` or ``scene -> (ModelConfig,
variables)`` (the released weights, a trained run), or a ``Calibrated`` / ``SampleSetSource``
wrapper of one; what each runs is ``kagt_jax.evaluation.programs.source_program``. Results:
``{"models": {NAME: {"scenes": {SCENE: {...}}, "avg": {...}, "var": {...}, "var_all": {...}}}}``.
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Callable, Sequence

import jax
import numpy as np

from kagt_jax.config import SCENES, DataConfig, ModelConfig, run_data_config  # noqa: F401
from kagt_jax.data import Split, eval_plan, load_split, make_batch
from kagt_jax.errors import UserError
from kagt_jax.evaluation.baselines import (
    FAN_HEADING_GRID,
    FAN_SPEED_GRID,
    SCV_HEADING_GRID,
    SCV_SPEED_GRID,
)
from kagt_jax.evaluation.categories import CATEGORIES
from kagt_jax.evaluation.metrics import (
    METRICS,
    cross_scene_variance,
    gather_real,
    summarize,
    var_all,
)
from kagt_jax.evaluation.programs import (  # noqa: F401  (re-exported: the sources)
    Calibrated,
    CVFan,
    ModelWrapper,
    ProgramOptions,
    SampledCV,
    SampleSetSource,
    source_program,
)
from kagt_jax.model.rng import STREAMS_VERSION, stream

EVAL_NODES_PER_BATCH = 1024  # pedestrian slots per evaluation batch (bin/eval.py's memory check)
KDE_FOLD = 0x4B4445  # folded into the scene key for KDE-NLL's own draw ("KDE")
DEFAULT_KDE_SAMPLES = 1000  # docs/decisions.md, "Field metrics" (two seeds agree on hotel)


def scene_index(scene: str) -> int:
    """The integer folded into a scene's sampling key: the ETH/UCY scenes keep their index
    (the published numbers' draws), any other name a stable hash of it."""
    if scene in SCENES:
        return SCENES.index(scene)
    return 1000 + zlib.crc32(scene.encode()) % (1 << 20)


def scene_key(seed: int, scene: str, streams: int = STREAMS_VERSION):
    """The evaluation's sampling key of ``scene`` for sampling seed ``seed``: the
    ``evaluation`` stream's root (``kagt_jax.model.rng.stream``) folded with the scene.
    ``streams=1`` gives the key of results recorded before the named streams (their
    ``result.json`` has no ``streams``): ``fold_in(PRNGKey(seed), scene index)``."""
    if streams == 1:
        return jax.random.fold_in(jax.random.PRNGKey(seed), scene_index(scene))
    if streams != STREAMS_VERSION:
        raise UserError(f"unknown random-stream version {streams} (1 or {STREAMS_VERSION})")
    return jax.random.fold_in(stream(seed, "evaluation"), scene_index(scene))


def tune_sampled_cv(split: Split, samples: int = 20, seed: int = 0, data_cfg=None,
                    headings=SCV_HEADING_GRID, speeds=SCV_SPEED_GRID) -> dict:
    """Choose the sampled-CV spreads on ``split`` (a validation split, never a test split):
    the grid point with the lowest per-agent best-of-``samples`` ADE. Returns ``{"heading_sd",
    "speed_sd", "ade", "fde", "grid": [[h, s, ade, fde], ...]}``."""
    key = stream(seed, "calibration")
    grid = []
    for h in headings:
        for sp in speeds:
            # ADE and FDE only: the choice needs no other metric (a smaller, faster program)
            a = evaluate_split(SampledCV((h, sp)), split, samples, key, data_cfg, metrics=())
            grid.append([h, sp, float(a["ade"].mean()), float(a["fde"].mean())])
    best = min(grid, key=lambda r: r[2])
    return {"heading_sd": best[0], "speed_sd": best[1], "ade": best[2], "fde": best[3],
            "grid": grid}


def tune_cv_fan(split: Split, samples: int = 20, data_cfg=None, headings=FAN_HEADING_GRID,
                speeds=FAN_SPEED_GRID) -> dict:
    """Choose a fan of ``samples`` constant-velocity tracks on ``split`` (a validation split,
    never a test split): the grid point of lowest per-agent best-of-``samples`` ADE + FDE.
    Returns ``{"heading_max", "speed_step", "ade", "fde", "grid": [[h, s, ade, fde]]}``."""
    grid = []
    for h in headings:
        for sp in speeds:
            a = evaluate_split(CVFan((h, sp)), split, samples, None, data_cfg, metrics=())
            grid.append([h, sp, float(a["ade"].mean()), float(a["fde"].mean())])
    best = min(grid, key=lambda r: r[2] + r[3])
    return {"heading_max": best[0], "speed_step": best[1], "ade": best[2], "fde": best[3],
            "grid": grid}


def evaluate_split(source, split: Split, samples: int = 20, key=None, data_cfg=None,
                   nodes_per_batch: int = EVAL_NODES_PER_BATCH, scene: str | None = None,
                   sampler: str = "mc", sampler_seed: int = 0, coherence: float = 1.0,
                   metrics=None, kde_samples: int = 0, tau: float = 1.0) -> dict:
    """Per-pedestrian arrays (``ade, fde, sq, fde_sq, mean_ade, mean_fde``, ``category``
    (``categories.categorize``), each of ``metrics`` (names of ``METRICS``, default all);
    models also ``nll``; ``kde_nll`` from ``kde_samples`` draws of their own when > 0, NaN
    for a deterministic baseline) and per-window ``joint_ade, joint_fde`` for one split, as
    concatenated numpy arrays. ``sampler``: ``kagt_jax.model.sampling.SAMPLERS`` (``qmc``
    draws its Sobol points from ``sampler_seed``; ``coherent`` uses ``coherence``); ``tau``
    scales the models' predicted sigmas (1: the paper's protocol; ``calibrate``).

    Batches use ``data_cfg.eval_buckets`` (few shapes: little compilation) at a fixed batch
    size per bucket; the samples are drawn per pedestrian (``sampling.pedestrian_noise``),
    so the numbers do not depend on the batching."""
    data_cfg = data_cfg or DataConfig()
    obs_len, pred_len = data_cfg.obs_len, data_cfg.pred_len
    metrics = tuple(METRICS) if metrics is None else tuple(metrics)
    key = stream(0, "evaluation") if key is None else key
    opts = ProgramOptions(samples, obs_len, pred_len, key, jax.random.fold_in(key, KDE_FOLD),
                          metrics, kde_samples, scene, sampler, sampler_seed, coherence, tau)
    prog = source_program(source, opts)
    acc: dict = {}
    outs = []
    plan = eval_plan(split, data_cfg.eval_buckets, nodes_per_batch, cap=False)
    for idx, n_pad in plan:
        b = make_batch(split, idx, n_pad)
        ids = np.maximum(idx, 0).astype(np.int32)
        o = prog.errors(b, ids)
        if prog.kde is not None:
            o = {**o, **prog.kde(b, ids)}
        outs.append((o, b.mask, idx))
    for o, m, idx in outs:  # fetch after dispatching everything
        o = jax.device_get(o)
        _check_finite(o, m, idx, split, scene)
        gather_real(o, m, acc)
    return {k: np.concatenate(v).astype(np.int32 if k == "category" else np.float64)
            for k, v in acc.items()}


class NonFiniteMetric(UserError):
    """A metric came out inf or NaN; the message names the scene, file and window."""


def _check_finite(out: dict, mask, idx, split: Split, scene) -> None:
    """Raise ``NonFiniteMetric`` when a real pedestrian's ADE, FDE or NLL is not finite."""
    real = np.asarray(mask) > 0
    for key in ("ade", "fde", "nll"):
        if key not in out:
            continue
        bad = ~np.isfinite(np.asarray(out[key])) & real
        if bad.any():
            b, j = (int(x) for x in np.argwhere(bad)[0])
            w = int(idx[b])
            raise NonFiniteMetric(
                f"{scene or split.name}: non-finite {key} ({np.asarray(out[key])[b, j]}) for "
                f"pedestrian slot {j} of window {w} (file {split.files[split.file_index[w]]}, "
                f"first frame index {int(split.start_frame[w])}); the model or the data "
                "gives values that are not numbers, so no table is printed")


def scene_summary(per_ped: dict) -> dict:
    s = summarize(per_ped)
    s["mean_ade"] = float(per_ped["mean_ade"].mean())
    s["mean_fde"] = float(per_ped["mean_fde"].mean())
    s["nll"] = float(per_ped["nll"].mean()) if "nll" in per_ped else float("nan")
    return s


def evaluate(sources: dict[str, object], scenes: Sequence[str] = SCENES, samples: int = 20,
             seed: int = 0, data_cfg: DataConfig | None = None, data_root=None,
             split: str = "test", repeats: int = 1,
             progress: Callable[[str], None] | None = None,
             splits: dict[str, Split] | None = None, sampler: str = "mc",
             coherence: float = 1.0, metrics=None, kde_samples: int = 0,
             by_category: bool = False, streams: int = STREAMS_VERSION) -> dict:
    """Evaluate every source on every scene's ``split``; returns the results dict.

    ``splits``: ``{name: Split}`` already loaded (any data, e.g. ``load_files``); then
    ``scenes`` is ignored and the table's columns are these names. A source that returns
    ``None`` for a scene leaves its cell empty. ``repeats > 1`` draws the samples with seeds
    ``seed .. seed + repeats - 1`` and reports the mean of each number over the repeats
    (``ade_sd``/``fde_sd`` give their spread). ``sampler``/``coherence``: how the models'
    samples are drawn (``evaluate_split``). ``metrics``: names of ``METRICS`` (default all);
    ``kde_samples > 0`` adds ``kde_nll`` from that many draws. ``by_category``: each model
    also gets ``"categories": {scene or "all": {category: summary}}`` (TrajNet++'s types,
    ``categories.CATEGORIES``; "all" pools the scenes' pedestrians). ``streams``: the
    random-stream version of the scene keys (``scene_key``; 1 re-evaluates older results).
    ``progress(label)``: called after each source's scene (and repeat) is scored, ``label``
    e.g. ``"kagt hotel"`` (the CLI's progress bar).
    """
    metrics = tuple(METRICS) if metrics is None else tuple(metrics)
    data_cfg = data_cfg or DataConfig()
    if splits is None:
        splits = {s: load_split(s, split, data_cfg, data_root) for s in scenes}
    scenes = list(splits)
    res = {"samples": samples, "seed": seed, "streams": streams, "repeats": repeats,
           "split": split,
           "sampler": sampler, "scenes": list(scenes), "metrics": list(metrics), "models": {}}
    if kde_samples:
        res["kde_samples"] = kde_samples
    if sampler == "coherent":
        res["coherence"] = coherence
    for name, source in sources.items():
        wrapped = isinstance(source, ModelWrapper)
        inner = source.source if wrapped else source
        if callable(inner):
            loaded = {s: inner(s) for s in scenes}
            covered = [s for s in scenes if loaded[s] is not None]
            source = (dataclasses.replace(source, source=loaded.__getitem__) if wrapped
                      else loaded.__getitem__)
        else:
            covered = list(scenes)
        per_scene, raws, cats = {}, [], []
        n_rep = 1 if isinstance(source, str) else repeats  # baselines are deterministic
        for r in range(n_rep):
            raw = []
            for scene in covered:
                key = scene_key(seed + r, scene, streams)
                arrs = evaluate_split(source, splits[scene], samples, key, data_cfg, scene=scene,
                                      sampler=sampler, sampler_seed=seed + r,
                                      coherence=coherence, metrics=metrics,
                                      kde_samples=kde_samples)
                if progress:
                    progress(f"{name} {scene}" + (f" ({r + 1}/{n_rep})" if n_rep > 1 else ""))
                per_scene.setdefault(scene, []).append(scene_summary(arrs))
                raw.append(arrs)
            if raw:
                raws.append(var_all(raw))
                if by_category:
                    cats.append(category_summaries(dict(zip(covered, raw, strict=True))))
        summ = {}
        for scene, lst in per_scene.items():
            summ[scene] = {k: float(np.mean([d[k] for d in lst])) for k in lst[0]}
            summ[scene]["ade_sd"] = float(np.std([d["ade"] for d in lst]))
            summ[scene]["fde_sd"] = float(np.std([d["fde"] for d in lst]))
        keys = ("ade", "fde", "var_ade", "var_fde", "joint_ade", "joint_fde", "mean_ade",
                "mean_fde", "nll", *metrics, *(("kde_nll",) if kde_samples else ()))
        full = len(covered) == len(scenes)
        nan = float("nan")
        avg = {k: float(np.mean([summ[s][k] for s in scenes])) if full else nan for k in keys}
        var = {k: cross_scene_variance([summ[s][k] for s in scenes]) if full else nan
               for k in ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde")}
        va = {k: float(np.mean([v[k] for v in raws])) if covered else nan
              for k in ("ade", "fde")}
        res["models"][name] = {"scenes": summ, "avg": avg, "var": var, "var_all": va}
        if by_category:
            res["models"][name]["categories"] = _mean_of(cats)
    return res


def category_summaries(per_scene: dict[str, dict]) -> dict:
    """``{scene, "all": {category: summary}}`` from ``evaluate_split`` arrays: every
    per-pedestrian number over the pedestrians of each category (``n_peds`` of them; a
    category with none is left out)."""
    out = {}
    groups = {**per_scene, "all": {k: np.concatenate([a[k] for a in per_scene.values()])
                                   for k in next(iter(per_scene.values()))
                                   if not k.startswith("joint_")}}
    for where, arrs in groups.items():
        out[where] = {}
        for code, cat in enumerate(CATEGORIES, start=1):
            sel = arrs["category"] == code
            if sel.any():
                out[where][cat] = scene_summary({k: v[sel] for k, v in arrs.items()
                                                 if not k.startswith("joint_")})
    return out


def _mean_of(reps: list[dict]) -> dict:
    """The mean over repeats of nested ``{where: {category: {key: float}}}`` summaries."""
    out = {}
    for where, by_cat in reps[0].items() if reps else ():
        out[where] = {}
        for cat, s in by_cat.items():
            out[where][cat] = {k: float(np.mean([r[where][cat][k] for r in reps])) for k in s}
    return out
