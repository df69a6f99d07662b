"""Model health: BatchNorm test-time gains, and a speed stress test on validation data.

``bn_health(variables, eps)``: for every BatchNorm layer (``batch_stats/<layer>``) its
smallest and largest running variance and its largest test-time gain
``1 / sqrt(var + eps)``: the factor by which the layer multiplies a shift of its input away
from the running mean at test time. In training each window is normalised by its own
statistics, so a collapsed running variance (a near-constant input channel) is invisible
there and blows up any test input that moves that channel (docs/decisions.md, "KAGT
readings").

``stress_test(cfg, variables, split)``: each window's positions scaled about each
pedestrian's first observed point by 1.5, 2 and 3 (``pos' = p0 + s (pos - p0)``,
``rel' = s rel``: every walker ``s`` times faster on the same path), scored by per-agent
best-of-K ADE/FDE and the model's NLL, beside constant velocity on the same scaled windows.
Run on a validation split it shows a model breaking on fast walkers without a test split.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from kagt_jax.config import Config
from kagt_jax.data import Split, load_split
from kagt_jax.evaluation.evaluate import evaluate_split, run_data_config, scene_key
from kagt_jax.model.rng import STREAMS_VERSION
from kagt_jax.training.loop import run_val_split
from kagt_jax.variants import VARIANTS

STRESS_SCALES = (1.0, 1.5, 2.0, 3.0)
# Warn when a BatchNorm whose input has passed a nonlinearity (the attention's own PReLU,
# model.attn_act = "inner") has a test-time gain above this: 6x the Base's largest
# tcn_bn1 gain (17) in the 15 committed Base runs, below the 214-304 of all 30 committed
# S-Graph/ST-Graph runs (docs/decisions.md, "KAGT readings").
GAIN_WARN = 100.0


def bn_health(variables: dict, eps: float, model_cfg=None) -> dict:
    """``{"layers": {name: {"min_var", "max_var", "max_gain"}}, "warnings": [...]}``."""
    layers = {}
    for name, st in sorted(variables.get("batch_stats", {}).items()):
        var = np.asarray(st["var"], np.float64)
        layers[name] = {"min_var": float(var.min()), "max_var": float(var.max()),
                        "max_gain": float(1.0 / np.sqrt(var.min() + eps))}
    warnings = []
    kinked = model_cfg is not None and VARIANTS[model_cfg.variant].spatial == "attention" \
        and model_cfg.attn_act == "inner" and model_cfg.spatial_norm == "bn"
    g = layers.get("tcn_bn1", {}).get("max_gain")
    if kinked and g is not None and g > GAIN_WARN:
        warnings.append(
            f"tcn_bn1 (the BatchNorm after the spatial attention and its PReLU) multiplies "
            f"input shifts by up to {g:.0f} at test time (smallest running variance "
            f"{layers['tcn_bn1']['min_var']:.2g}; the Base's is 11-17): a collapsed "
            "normalisation that breaks on inputs unlike the training windows (e.g. fast "
            "walkers); run the stress test (bin/eval.py --stress)")
    return {"eps": eps, "layers": layers, "warnings": warnings}


def scale_split(split: Split, s: float) -> Split:
    """``split`` with every walker ``s`` times faster about its first observed point."""
    p0 = split.pos[:, :1]
    pos = (p0 + s * (split.pos - p0)).astype(np.float32)
    rel = (s * split.rel).astype(np.float32)
    m = split.mask[:, None, :, None]
    return dataclasses.replace(split, name=f"{split.name}x{s:g}", pos=pos * m, rel=rel * m)


def stress_test(cfg: Config, variables: dict, split: Split, scales=STRESS_SCALES,
                samples: int = 20, seed: int = 0, source=None,
                streams: int = STREAMS_VERSION) -> dict:
    """``{"split", "samples", "seed", "scales": {"2": {"ade", "fde", "nll", "cv_ade",
    "cv_fde"}, ...}}`` for one model on one (validation) split; ``source``: what is scored
    instead of the run's own sampler (e.g. its learned sample set, whose NLL is the
    backbone's Gaussian's). ``streams``: the random-stream version of its key
    (``evaluate.scene_key``; 1 for results recorded before the named streams)."""
    data_cfg = run_data_config(cfg)
    key = scene_key(seed, cfg.scene, streams)
    out = {"split": split.name, "samples": samples, "seed": seed, "scales": {}}
    for s in scales:
        sp = scale_split(split, s)
        m = evaluate_split(source or (cfg.model, variables), sp, samples, key, data_cfg)
        cv = evaluate_split("cv", sp, samples, key, data_cfg)
        out["scales"][f"{s:g}"] = {
            "ade": float(m["ade"].mean()), "fde": float(m["fde"].mean()),
            "nll": float(m["nll"].mean()), "cv_ade": float(cv["ade"].mean()),
            "cv_fde": float(cv["fde"].mean())}
    return out


def stress_split(cfg: Config, data_root=None) -> Split:
    """The validation windows a run's stress test uses: those it validated on."""
    return run_val_split(cfg, load_split(cfg.scene, "val", run_data_config(cfg), data_root))


def run_health(cfg: Config, variables: dict, data_root=None, samples: int = 20,
               seed: int = 0, streams: int = STREAMS_VERSION) -> dict:
    """``{"health": bn_health(...), "stress": stress_test(...) on the run's val split}``."""
    return {"health": bn_health(variables, cfg.model.bn_eps, cfg.model),
            "stress": stress_test(cfg, variables, stress_split(cfg, data_root),
                                  samples=samples, seed=seed, streams=streams)}


def format_health(name: str, h: dict) -> str:
    """Plain-text lines: one per BatchNorm layer, then the warnings."""
    lines = [f"{name}: BatchNorm running variances and test-time gains (eps {h['eps']:g})",
             f"  {'layer':<10}{'min var':>12}{'max var':>12}{'max gain':>10}"]
    for layer, d in h["layers"].items():
        lines.append(f"  {layer:<10}{d['min_var']:>12.3g}{d['max_var']:>12.3g}"
                     f"{d['max_gain']:>10.1f}")
    lines += [f"  warning: {w}" for w in h["warnings"]]
    return "\n".join(lines)


def format_stress(name: str, st: dict) -> str:
    lines = [f"{name}: stress test on {st['split']} (per-agent best of {st['samples']}, "
             f"walkers scaled about their first observed point)",
             f"  {'scale':<7}{'ADE':>8}{'FDE':>8}{'NLL':>9}{'CV ADE':>9}{'CV FDE':>9}"]
    for s, d in st["scales"].items():
        lines.append(f"  x{s:<6}{d['ade']:>8.3f}{d['fde']:>8.3f}{d['nll']:>9.3f}"
                     f"{d['cv_ade']:>9.3f}{d['cv_fde']:>9.3f}")
    return "\n".join(lines)
