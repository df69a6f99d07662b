"""The committed study's results, read and aggregated (no formatting, no figures).

``load(root)`` reads ``<root>/runs/*/`` (the study's run folders: ``result.json``,
``metrics.jsonl``, ``config.json``) and ``<root>/baselines/<sampler>.json`` into
``{"runs": {config: {scene: {seed: run}}}, "baselines": {sampler: eval json}, "root",
"health": results/screening/health.json}``.
Per-seed values come as ``{scene: {seed: value}}`` plus ``"avg"``/``"var"`` over the seeds
that have all five scenes (AVG and Var per seed over the scenes, then over seeds).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_jax.model.sampling import NOISE_SAMPLERS
from kagt_repro.paper import CHOSEN, CHOSEN_TAG, config_of, label

STUDY_SEEDS = (0, 1, 2)
FULL_SEEDS = len(STUDY_SEEDS)
NO_ETH = tuple(sc for sc in SCENES if sc != "eth")  # the AVG without ETH's fast walkers
SAMPLER_NAMES = NOISE_SAMPLERS


def chosen_key(config: str) -> str:
    """The ``runs`` key of a study configuration re-run with the chosen reading."""
    return f"{config}@{CHOSEN}"


def reading_key(config: str, reading: str | None) -> str:
    """The ``runs`` key of a study configuration's runs in ``reading`` (None: the committed
    study's untagged runs); the Base has one set of runs for every reading."""
    return config if reading is None or config == "base" else chosen_key(config)


# The runs the sampled-futures figures show: the Base and KAGT in the default reading.
SAMPLE_MODELS = ("base", chosen_key("st_graph-a0.3"))


def lineup(data: dict, configs) -> list[tuple[str, str]]:
    """``[(runs key, label)]`` of a table over the study ``configs``, those with runs only:
    the Base, each KAGT configuration in the default reading, then the same configurations
    in the committed study's reading (labelled as such, ``paper.label``)."""
    keys = ["base"] if "base" in configs else []
    keys += [chosen_key(c) for c in configs if c != "base"]
    keys += [c for c in configs if c != "base"]
    return [(k, label(k)) for k in keys if data["runs"].get(k)]


def load(root: str | Path = "results", seeds=STUDY_SEEDS) -> dict:
    """``{"runs": {config: {scene: {seed: run}}}, "baselines": {sampler: eval json}}``, the
    runs of the study's ``seeds`` only (extra seeds of a diagnostic are left out). The
    chosen reading's runs (``*-<reading>_tables``) are under ``chosen_key(config)``."""
    root = Path(root)
    runs: dict = {}
    for f in sorted((root / "runs").iterdir()) if (root / "runs").is_dir() else []:
        key = config_of(f.name)
        if key is None and (chosen := config_of(f.name, CHOSEN_TAG)) is not None:
            key = chosen_key(chosen)  # the chosen reading's re-run (issue 18)
        if key is None or not (f / "result.json").is_file():
            continue
        res = json.loads((f / "result.json").read_text())
        cfg = json.loads((f / "config.json").read_text())
        val = []
        if (f / "metrics.jsonl").is_file():
            for line in (f / "metrics.jsonl").read_text().splitlines():
                if line.strip():
                    val.append(json.loads(line)["val_loss"])
        seed = int(cfg["train"]["seed"])
        if seed not in seeds:
            continue
        runs.setdefault(key, {}).setdefault(cfg["scene"], {})[seed] = {
            "name": f.name, "result": res, "val": val}
    base = {}
    for f in sorted((root / "baselines").glob("*.json")) if (root / "baselines").is_dir() else []:
        base[f.stem] = json.loads(f.read_text())
    cache = root / "screening" / "health.json"
    health = json.loads(cache.read_text()) if cache.is_file() else {}
    return {"runs": runs, "baselines": base, "root": str(root), "health": health}


def stress_health(data: dict, run: dict) -> dict | None:
    """A run's ``{"health", "stress"}``: from its ``result.json`` (runs exported since issue
    18) or from ``results/screening/health.json`` (older runs: ``bin/study.py --health``
    fills it); None when neither has it."""
    return known_stress(run["name"], run["result"], data.get("health", {}))


def known_stress(name: str, result: dict, cache: dict) -> dict | None:
    """``{"health", "stress"}`` of run ``name`` from its ``result`` or else ``cache``."""
    if "health" in result and "stress" in result:
        return {"health": result["health"], "stress": result["stress"]}
    return cache.get(name)


def metric(run: dict, key: str, sampler: str = "mc") -> float:
    r = run["result"]
    if sampler != "mc":
        r = r.get("samplers", {}).get(sampler, {})
    v = r.get(key)
    return float("nan") if v is None else float(v)


def seeds_of(data: dict, config: str) -> list[int]:
    by_scene = data["runs"].get(config, {})
    return sorted({s for sc in by_scene.values() for s in sc})


def by_seed(data: dict, config: str, value) -> dict:
    """``{scene: {seed: value(run)}}`` (runs where ``value`` gives None are left out) plus
    ``"avg"``/``"var"``: ``{seed: value}`` over the seeds that have all five scenes."""
    by_scene = data["runs"].get(config, {})
    out = {sc: {s: v for s, r in by_scene.get(sc, {}).items() if (v := value(r)) is not None}
           for sc in SCENES}
    full = [s for s in seeds_of(data, config) if all(s in out[sc] for sc in SCENES)]
    out["avg"] = {s: float(np.mean([out[sc][s] for sc in SCENES])) for s in full}
    out["var"] = {s: float(np.var([out[sc][s] for sc in SCENES])) for s in full}
    return out


def per_seed(data: dict, config: str, key: str, sampler: str = "mc") -> dict:
    """``_by_seed`` of the result ``key`` under ``sampler``."""
    return by_seed(data, config, lambda r: metric(r, key, sampler))


def var_all(data: dict, config: str, which: str) -> dict:
    """Table 2's VarAll per seed, pooled from each scene's (value, Var, pedestrian count)."""
    by_scene = data["runs"].get(config, {})
    out = {}
    for s in seeds_of(data, config):
        if not all(s in by_scene.get(sc, {}) for sc in SCENES):
            continue
        rs = [by_scene[sc][s]["result"] for sc in SCENES]
        if any("n_peds" not in r for r in rs):
            continue
        n = np.array([r["n_peds"] for r in rs], float)
        m = np.array([r[which] for r in rs])
        v = np.array([r[f"var_{which}"] for r in rs])
        pooled = (n * (v * v + m * m)).sum() / n.sum() - ((n * m).sum() / n.sum()) ** 2
        out[s] = float(math.sqrt(max(pooled, 0.0)))
    return out


def best_val(data: dict, config: str) -> dict:
    """``_by_seed`` of each run's lowest validation NLL: what choosing a checkpoint, or a
    configuration, on val sees."""
    return by_seed(data, config, lambda r: min(r["val"]) if r["val"] else None)


def paired(data, a_cfg: str, b_cfg: str, key: str) -> dict:
    """``{scene, "avg" or "avg_no_eth": [a - b per seed present in both]}``. ``avg_no_eth``
    averages the four scenes other than eth per seed (seeds with those four in both)."""
    pa, pb = per_seed(data, a_cfg, key), per_seed(data, b_cfg, key)
    out = {k: [pa[k][s] - pb[k][s] for s in sorted(pa[k]) if s in pb[k]]
           for k in (*SCENES, "avg")}
    seeds = sorted(set.intersection(*[set(pa[sc]) & set(pb[sc]) for sc in NO_ETH]))
    out["avg_no_eth"] = [float(np.mean([pa[sc][s] - pb[sc][s] for sc in NO_ETH]))
                         for s in seeds]
    return out


def avg_mean(data, cfg, key, seeds, sampler="mc", scenes=SCENES):
    """Mean over ``seeds`` of the per-seed AVG over ``scenes`` (seeds with all of them)."""
    ps = per_seed(data, cfg, key, sampler)
    v = [float(np.mean([ps[sc][s] for sc in scenes])) for s in seeds
         if all(s in ps[sc] for sc in scenes)]
    return float(np.mean(v)) if v else float("nan")
