"""Issue 32's final comparison: the Base, KAGT rb and the winner (``kagt_plus``: KAGT rb with
its learned sample set) on all five scenes at every committed seed (0-4), every metric, and
the claims with the paired bootstrap of docs/RESULTS.md.

Per run folder: the Base and KAGT numbers are the run's ``result.json`` (the paper's
sampler, best of 20) and ``per_ped.npz``; the set's are ``sample_set.json`` ("test", and
"stress" once ``bin/forecast.py --stress`` has run) and ``sample_set_per_ped.npz``. A seed
counts for a model when all five scenes have it. ``add_set_stress`` runs the val stress test
on a run's set (what ``bin/eval.py --stress`` does for the run's own sampler).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_jax.evaluation.evaluate import SampleSetSource
from kagt_jax.evaluation.health import stress_split, stress_test
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import SET_JSON, load_sample_set
from kagt_repro.aggregate import known_stress
from kagt_repro.forecaster import METRIC_COLS, RESULTS, folder_of, screen
from kagt_repro.per_ped import SET_PER_PED, fan_per_seed, judge, per_ped_files, scv_per_seed

FINAL_SEEDS = (0, 1, 2, 3, 4)
# model -> (backbone of forecaster.BACKBONES, where its numbers are)
# "paired": the set with its samples paired across pedestrians (SetConfig.assign; chosen by
# rule 5, docs/decisions.md): only the joint metrics (Col-I, COL, joint ADE / FDE) differ.
MODELS = {"Base": ("base", "run"), "KAGT rb": ("rb", "run"),
          "KAGT rb + learned set (unpaired)": ("rb", "set"),
          "kagt_plus (KAGT rb + learned set, paired)": ("rb", "paired")}
CATEGORIES = ("static", "linear", "interacting", "non-linear")
# Rule 2b's option for the Base (docs/decisions.md), when it chose one: its row and the
# claim "KAGT rb beats the Base" judged against it too.
BASE_AUG_NAMES = {"baseaug": "Base + speed augmentation (rule 2b)",
                  "baserf": "Base + rotation / flips (rule 2b)"}


def base_augmentation(root=RESULTS / "runs") -> str | None:
    """The backbone rule 2b chose for the Base (``"baseaug"`` / ``"baserf"``), or None
    (the plain Base, or no choice yet)."""
    chosen = screen(root)["base_augmentation"]
    bb = chosen.split()[0] if chosen else None
    return bb if bb in BASE_AUG_NAMES else None


def models(root=RESULTS / "runs") -> dict:
    """``MODELS`` with rule 2b's Base after the plain Base, when it chose one."""
    bb = base_augmentation(root)
    if bb is None:
        return dict(MODELS)
    items = list(MODELS.items())
    return dict(items[:1] + [(BASE_AUG_NAMES[bb], (bb, "run"))] + items[1:])


def _numbers(backbone: str, where: str, scene: str, seed: int, root) -> dict | None:
    f = folder_of(backbone, scene, seed, root)
    path = f / ("result.json" if where == "run" else SET_JSON)
    if not path.is_file():
        return None
    d = json.loads(path.read_text())
    if where == "run":
        return d
    if where == "paired":
        return {**d["pairing"]["test"], "stress": d.get("stress")} if "pairing" in d else None
    return {**d["test"], "stress": d.get("stress")}


def collect(root=RESULTS / "runs", seeds=FINAL_SEEDS) -> dict:
    """``{model: {seed: {scene: numbers}}}`` for the seeds with all five scenes."""
    out = {}
    for model, (bb, where) in models(root).items():
        got = {}
        for sd in seeds:
            per = {sc: _numbers(bb, where, sc, sd, root) for sc in SCENES}
            if all(v is not None for v in per.values()):
                got[sd] = per
        out[model] = got
    return out


def _ms(v: list[float], digits: int = 3) -> str:
    if not v:
        return "-"
    if len(v) == 1:
        return f"{v[0]:.{digits}f}"
    return f"{np.mean(v):.{digits}f}±{np.std(v, ddof=1):.{digits}f}"


def metric_rows(data: dict) -> list[str]:
    lines = ["| model | seeds | " + " | ".join(h for _, h in METRIC_COLS) + " |",
             "|---|---|" + "---|" * len(METRIC_COLS)]
    base = json.loads((RESULTS / "baselines" / "mc.json").read_text())["models"]
    fan = RESULTS / "baselines" / "fan_all.json"  # the CV fan, every metric (issue 49 item 3)
    if fan.is_file():
        base = {**base, "fan": json.loads(fan.read_text())["models"]["fan"]}
    for key, label in (("scv", "sampled constant velocity"),
                       ("fan", "a fan of constant-velocity tracks"), ("cv", "constant velocity")):
        if key not in base:
            continue
        a = base[key]["avg"]
        lines.append(f"| {label} | - | " + " | ".join(
            "-" if a.get(k) is None or a[k] != a[k] else f"{a[k]:.3f}"
            for k, _ in METRIC_COLS) + " |")
    for model, per in data.items():
        cells = []
        for k, _ in METRIC_COLS:
            v = [float(np.mean([per[s][sc][k] for sc in SCENES])) for s in per
                 if all(per[s][sc].get(k) is not None for sc in SCENES)]
            cells.append(_ms(v))
        lines.append(f"| {model} | {', '.join(map(str, per)) or '-'} | " + " | ".join(cells)
                     + " |")
    return lines


def category_rows(data: dict) -> list[str]:
    """Best-of-20 ADE / FDE per TrajNet++ category, pooled over the five scenes'
    pedestrians per seed, then mean over seeds."""
    lines = ["| model | " + " | ".join(CATEGORIES) + " |", "|---|" + "---|" * len(CATEGORIES)]
    for model, per in data.items():
        cells = []
        for c in CATEGORIES:
            a, f = [], []
            for s in per:
                cs = [per[s][sc].get("categories", {}).get(c) for sc in SCENES]
                n = sum(x["n_peds"] for x in cs if x)
                if n:
                    a.append(sum(x["ade"] * x["n_peds"] for x in cs if x) / n)
                    f.append(sum(x["fde"] * x["n_peds"] for x in cs if x) / n)
            cells.append(f"{np.mean(a):.2f} / {np.mean(f):.2f}" if a else "-")
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    return lines


def stress_rows(data: dict, root=RESULTS / "runs") -> list[str]:
    """The val stress test: best-of-20 val ADE with every walker 2x / 3x faster, as a ratio
    to the same scene's and seed's Base (mean over seeds of the AVG over scenes)."""
    cache_f = Path(root).parent / "screening" / "health.json"
    cache = json.loads(cache_f.read_text()) if cache_f.is_file() else {}
    table = models(root)

    def st(model, s, sc):
        n = data[model][s][sc]
        bb, where = table[model]
        if where in ("set", "paired"):
            return n.get("stress")
        name = folder_of(bb, sc, s, root).name
        got = known_stress(name, n, cache)
        return got and got["stress"]

    lines = ["| model | seeds | ADE x2 / Base x2 | ADE x3 / Base x3 | val ADE x1 |",
             "|---|---|---|---|---|"]
    for model, per in data.items():
        r2, r3, r1, seeds = [], [], [], []
        for s in per:
            if s not in data["Base"]:
                continue
            q = [(st(model, s, sc), st("Base", s, sc)) for sc in SCENES]
            if any(a is None or b is None for a, b in q):
                continue
            seeds.append(s)
            r2.append(np.mean([a["scales"]["2"]["ade"] / b["scales"]["2"]["ade"] for a, b in q]))
            r3.append(np.mean([a["scales"]["3"]["ade"] / b["scales"]["3"]["ade"] for a, b in q]))
            r1.append(np.mean([a["scales"]["1"]["ade"] for a, _ in q]))
        lines.append(f"| {model} | {', '.join(map(str, seeds)) or '-'} | {_ms(r2, 2)} | "
                     f"{_ms(r3, 2)} | {_ms(r1, 3)} |")
    return lines


def seeds_needed(ci: dict) -> int | None:
    """For an interval that contains 0: the seeds at which its half-width would shrink to
    the size of the difference, if it narrows as 1/sqrt(seeds) (None when the difference
    is 0)."""
    half, d = (ci["hi"] - ci["lo"]) / 2, abs(ci["diff"])
    if d == 0:
        return None
    return math.ceil(len(ci["seeds"]) * (half / d) ** 2)


def claims(root=RESULTS / "runs", seeds=FINAL_SEEDS, data_root=None,
           with_scv: bool = True) -> list[dict]:
    """``per_ped.judge`` of the final claims at ``seeds``; an undecided row also gives
    ``seeds_needed``. ``with_scv=False`` leaves out the claims against the baselines,
    sampled CV and the CV fan (their per-pedestrian errors: ``per_ped.SCV_PER_PED`` and
    ``FAN_PER_PED`` on the default data, evaluated on another). Each row's ``baseline``
    says whether it is one of those."""
    base = per_ped_files("base", "per_ped.npz", seeds, root)
    kagt = per_ped_files("rb", "per_ped.npz", seeds, root)
    sets = per_ped_files("rb", SET_PER_PED, seeds, root)
    pairs = [("KAGT rb beats the Base", kagt, base)]
    bb = base_augmentation(root)
    if bb is not None:
        pairs.append((f"KAGT rb beats the {BASE_AUG_NAMES[bb].split(' (')[0]}", kagt,
                      per_ped_files(bb, "per_ped.npz", seeds, root)))
    pairs.append(("kagt_plus beats KAGT rb", sets, kagt))
    read = len(pairs)  # the claims against the baselines come after these
    if with_scv:
        scv = scv_per_seed(seeds, data_root)
        pairs += [("kagt_plus beats sampled CV", sets, scv),
                  ("KAGT rb beats sampled CV", kagt, scv),
                  ("kagt_plus beats the CV fan", sets, fan_per_seed(seeds, data_root))]
    rows = judge(pairs)
    names = {name for name, *_ in pairs[read:]}
    for r in rows:
        r["seeds_needed"] = seeds_needed(r["ade"]) if r["verdict"].startswith("cannot") else None
        r["baseline"] = r["claim"] in names
    return rows


def read_claims(rows: list[dict]) -> list[dict]:
    """The rows of ``claims(...)`` that ``claims(..., with_scv=False)`` gives (each claim's
    bootstrap draws from its own seed, so they are the same numbers): the README's and
    docs/RESULTS.md's claims out of the forecaster page's, without judging them twice."""
    return [r for r in rows if not r["baseline"]]


def seeds_label(seeds) -> str:
    """``"seeds 0-4"`` for a run of consecutive seeds, else ``"seeds 0, 2"``."""
    seeds = list(seeds)
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def _ci(x: dict) -> str:
    return f"{x['diff']:+.3f} [{x['lo']:+.3f}, {x['hi']:+.3f}]"


def _verdict(r: dict) -> str:
    return r["verdict"] + (f" (about {r['seeds_needed']} seeds would tell)"
                           if r.get("seeds_needed") else "")


def claim_sentences(rows: list[dict]) -> list[str]:
    """One bullet per claim (the README, docs/RESULTS.md and docs/guide.md all show these
    lines, rendered from the same committed files)."""
    return [f"- **{r['claim']}** at {seeds_label(r['ade']['seeds'])}: ADE {_ci(r['ade'])} m, "
            f"FDE {_ci(r['fde'])} m (difference, 95% interval): {_verdict(r)}." for r in rows]


def add_set_stress(folder, data_root=None) -> dict:
    """The val stress test of a run's learned set, stored in its ``sample_set.json``."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    src = SampleSetSource((cfg.model, variables), load_sample_set(folder))
    st = stress_test(cfg, variables, stress_split(cfg, data_root), source=src)
    f = folder / SET_JSON
    d = json.loads(f.read_text())
    d["stress"] = st
    f.write_text(json.dumps(d, indent=2) + "\n")
    return st


def section(root=RESULTS / "runs", claim_rows: list[dict] | None = None) -> list[str]:
    data = collect(root)
    if not any(data.values()):
        return []
    lines = ["## The final comparison: every committed seed (issue 32)", "",
             "AVG over the five test scenes, mean ± sd over the seeds that have all five "
             "(`python bin/forecast.py --report`; the runs of seeds 3-4 were trained at one "
             "commit, recorded in each `result.json`). The Base and KAGT rb with the paper's "
             "sampler (independent draws, tau 1); kagt_plus is the winner of the screening "
             "above, its samples paired across pedestrians by rule 5 (the unpaired set "
             "differs only in the joint columns and Col-I). Best of 20 per agent unless a "
             "column says otherwise.", "",
             *metric_rows(data), "",
             "Per TrajNet++ category (best of 20 ADE / FDE, pooled over the five scenes):", "",
             *category_rows(data), "",
             "Val stress test (every walker 2x / 3x faster on each run's val split; ratio to "
             "the same seed's Base, AVG over scenes; `ADE x1`: the unscaled val split):", "",
             *stress_rows(data, root), ""]
    if claim_rows:
        lines += ["Claims at these seeds (paired bootstrap over seeds and pedestrians; "
                  "sampled CV's one draw stands beside every seed):", "",
                  "| claim | seeds | ADE difference (m), 95% interval | FDE difference | "
                  "verdict |", "|---|---|---|---|---|"]
        for r in claim_rows:
            lines.append(f"| {r['claim']} | {', '.join(map(str, r['ade']['seeds']))} | "
                         f"{_ci(r['ade'])} | {_ci(r['fde'])} | {_verdict(r)} |")
        lines.append("")
    return lines
