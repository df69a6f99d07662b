"""The paper's claims judged with uncertainty: paired bootstrap intervals over seeds and
pedestrians (issue 18), from the committed runs' ``per_ped.npz``.

A comparison "A beats B" looks at ``D = A - B``, each test pedestrian's per-agent best-of-20
ADE (or FDE) of config A minus that of config B for the same seed (the runs of a scene see
the same pedestrians in the same order). The statistic is the paper's AVG: the mean over
the five scenes of the mean over seeds of the mean over pedestrians of ``D``. A bootstrap
replicate draws the seeds with replacement and, per scene, the pedestrians with replacement
(one draw for all seeds: the pedestrians are the same), and recomputes the statistic;
``REPS`` replicates from a fixed generator, so the report is byte-reproducible. The 95%
percentile interval gives the verdict: below zero "holds", above zero "does not hold", else
"cannot tell at this many seeds", which is also the verdict from a single seed
(``MIN_SEEDS``: one seed's interval covers the pedestrians only). With three seeds the seed
level has only ten distinct draws, so the interval is wide exactly when the seeds disagree.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES
from kagt_repro.aggregate import reading_key
from kagt_repro.paper import CHOSEN, CLAIMS, LABELS
from kagt_repro.results import load_per_ped

REPS = 1000
LEVEL = 0.95
CHUNK = 100  # replicates resampled at once (memory: CHUNK x pedestrians x seeds)


def per_ped(data, config: str) -> dict[int, dict[str, dict[str, np.ndarray]]]:
    """``{seed: {scene: {"ade", "fde"}}}`` for the seeds with a ``per_ped.npz`` on all five
    scenes."""
    runs = data["runs"].get(config, {})
    out: dict = {}
    root = Path(data["root"]) / "runs"
    for seed in sorted({s for sc in runs.values() for s in sc}):
        arrs = {}
        for sc in SCENES:
            r = runs.get(sc, {}).get(seed)
            got = load_per_ped(root / r["name"]) if r else None
            if got is None:
                break
            arrs[sc] = {k: v.astype(np.float64) for k, v in got.items()}
        else:
            out[seed] = arrs
    return out


@functools.lru_cache(maxsize=4)
def _draws(seed: int, reps: int, K: int, ns: tuple) -> tuple:
    """The bootstrap's draws, ``((sw [m, K], (counts [m, n] per scene)) per chunk)``: each
    replicate's seed draw and how often it draws each pedestrian, from
    ``default_rng(seed)``. They depend on the sizes alone (seeds ``K``, pedestrians ``ns``
    per scene), so every comparison of the same sizes reuses them (kept as uint8 where
    they fit: a pedestrian is drawn about once per replicate)."""
    rng = np.random.default_rng(seed)
    out = []
    for lo in range(0, reps, CHUNK):
        m = min(CHUNK, reps - lo)
        sw = rng.integers(0, K, size=(m, K))  # the seed draw of each replicate
        counts = []
        for n in ns:
            idx = rng.integers(0, n, size=(m, n)) + (np.arange(m) * n)[:, None]
            c = np.bincount(idx.ravel(), minlength=m * n).reshape(m, n)  # draws per ped
            counts.append(c.astype(np.uint8) if c.max() < 256 else c)
        out.append((sw, tuple(counts)))
    return tuple(out)


def paired_bootstrap(a: dict, b: dict, scenes=SCENES, reps: int = REPS, level: float = LEVEL,
                     seed: int = 0) -> dict | None:
    """``{"diff", "lo", "hi", "seeds"}``: the AVG of ``a - b`` and its bootstrap interval,
    over the seeds both have; ``a``/``b`` are ``{seed: {scene: array [n]}}``. None without a
    common seed. (``{seed: {scene: {key: array}}}`` gives ``{key: that dict}``, every key
    from the same draws.)"""
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return None
    first = a[seeds[0]][scenes[0]]
    keys = list(first) if isinstance(first, dict) else [None]
    get = (lambda x, k: x) if keys == [None] else (lambda x, k: x[k])
    K, J = len(seeds), len(keys)
    # [J * K, n] per scene: metric-major rows of a - b, paired by seed and pedestrian
    d = {sc: np.stack([get(a[s][sc], k) - get(b[s][sc], k) for k in keys for s in seeds])
         for sc in scenes}
    stats = np.zeros((reps, J))
    lo = 0
    for sw, counts in _draws(seed, reps, K, tuple(d[sc].shape[1] for sc in scenes)):
        m = sw.shape[0]
        acc = np.zeros((m, J))
        for sc, c in zip(scenes, counts, strict=True):
            n = d[sc].shape[1]
            per_seed = (c.astype(np.int64) @ d[sc].T / n).reshape(m, J, K)  # resampled means
            acc += np.take_along_axis(per_seed, sw[:, None, :], axis=2).mean(axis=2)
        stats[lo:lo + m] = acc / len(scenes)
        lo += m
    q = (1 - level) / 2
    out = {}
    for j, k in enumerate(keys):
        point = float(np.mean([d[sc][j * K:(j + 1) * K].mean() for sc in scenes]))
        out[k] = {"diff": point, "lo": float(np.quantile(stats[:, j], q)),
                  "hi": float(np.quantile(stats[:, j], 1 - q)), "seeds": seeds}
    return out[None] if keys == [None] else out


# Below this many common seeds the seed level of the bootstrap has one draw: the interval
# covers the pedestrians only, not how much another initial draw moves the result (the
# study's spread between seeds is up to 3 m on eth), so it gives no verdict.
MIN_SEEDS = 2


def verdict(ci: dict | None) -> str:
    if ci is None:
        return "not measurable yet"
    if len(ci.get("seeds", ())) < MIN_SEEDS:
        return "cannot tell at this many seeds"
    if ci["hi"] < 0:
        return "holds"
    if ci["lo"] > 0:
        return "does not hold"
    return "cannot tell at this many seeds"


def _combine(verdicts: list[str]) -> str:
    """"A beats B and C": holds if both hold, does not hold if either does not."""
    if any(v == "not measurable yet" for v in verdicts):
        return "not measurable yet"
    if all(v == "holds" for v in verdicts):
        return "holds"
    if any(v == "does not hold" for v in verdicts):
        return "does not hold"
    return "cannot tell at this many seeds"


SHORT = {"kagt_beats_base": "KAGT beats the Base", "alpha_0.3_best": "alpha 0.3 is the best",
         "st_beats_s_and_t": "ST-Graph beats S-Graph and T-Graph",
         "mmd_helps": "the MMD term helps"}
# Claims beside the paper's three (paper.CLAIMS). The paper credits the MMD term with the
# gain over the Base ("with our introduced domain adaption method, the average error ... has
# achieved a decrease, which approves the effectiveness of the mixed loss approach"), but its
# Table 3 has no KAGT without it; the alpha-0 runs isolate the term.
TEXTS = {**CLAIMS, "mmd_helps": "the MMD term lowers the error: KAGT at alpha 0.3 beats the "
                                "same model trained on the NLL alone (alpha 0; our comparison)"}
# claim -> the (A, B) comparisons "A beats B" it consists of (study configuration names)
COMPARISONS = {
    "kagt_beats_base": [("st_graph-a0.3", "base")],
    "alpha_0.3_best": [("st_graph-a0.3", "st_graph-a0.1"), ("st_graph-a0.3", "st_graph-a0.5")],
    "st_beats_s_and_t": [("st_graph-a0.3", "s_graph-a0.3"), ("st_graph-a0.3", "t_graph-a0.3")],
    "mmd_helps": [("st_graph-a0.3", "st_graph-a0")],
}


def judge(data, reading: str | None = None) -> list[dict]:
    """Each claim's comparisons for the study's runs (``reading`` None) or for the runs of
    the chosen reading (every KAGT variant and alpha its own runs, never the study's; the
    Base is the study's, as in the tables): ``[{"claim", "text", "rows": [{"a", "b", "ci": {"ade",
    "fde"} or None, "verdict"}], "verdict"}]``, the verdict from the ADE interval."""
    cache: dict = {}

    def pp(c):
        if c not in cache:
            cache[c] = per_ped(data, reading_key(c, reading))
        return cache[c]

    out = []
    for claim, comps in COMPARISONS.items():
        rows = []
        for a, b in comps:
            ci = paired_bootstrap(pp(a), pp(b))
            rows.append({"a": a, "b": b, "ci": ci, "verdict": verdict(ci and ci["ade"])})
        out.append({"claim": claim, "text": TEXTS[claim], "rows": rows,
                    "verdict": _combine([r["verdict"] for r in rows])})
    return out


def section(data) -> list[str]:
    """docs/RESULTS.md's section: both readings, ADE and FDE."""
    out = ["## Claims with uncertainty (paired bootstrap over seeds and pedestrians)", "",
           f"Each cell: config A minus config B, the AVG over the five scenes of per-agent "
           f"best-of-20 errors (m; negative: A is better), paired by seed and test "
           f"pedestrian, with its {int(LEVEL * 100)}% bootstrap interval ({REPS} replicates "
           "drawing seeds and pedestrians; `kagt_repro/claims.py`, from each run's "
           "`per_ped.npz`, `python bin/study.py --per-ped`). Verdict from the ADE interval: "
           "holds (below 0), does not hold (above 0), cannot tell at this many seeds "
           "(it contains 0, or it comes from one seed and so covers the pedestrians "
           "only). The default reading's rows (first) use its own runs of every KAGT variant "
           "and alpha (not measurable until they exist) and the study's Base. The last "
           "claim is ours: the paper credits the MMD term with its gain over the Base, "
           "and its Table 3 has no KAGT without the term; the alpha-0 runs isolate it.", "",
           "| reading | claim | A - B | seeds | ADE | FDE | verdict |",
           "|---|---|---|---|---|---|---|"]
    for reading, label in ((CHOSEN, CHOSEN), (None, "study")):
        for c in judge(data, reading):
            text = SHORT[c["claim"]]
            for r in c["rows"]:
                ci = r["ci"] or {}
                seeds = ", ".join(map(str, ci["ade"]["seeds"])) if ci else "-"
                out.append(f"| {label} | {text} | {_short(r['a'])} - {_short(r['b'])} | "
                           f"{seeds} | {_cell(ci.get('ade'))} | {_cell(ci.get('fde'))} | "
                           f"{r['verdict']} |")
            if len(c["rows"]) > 1:
                out.append(f"| {label} | {text} | both | | | | **{c['verdict']}** |")
    return out + [""]


def _short(c: str) -> str:
    return LABELS[c].replace(" (ours)", "")


def _cell(ci: dict | None) -> str:
    if ci is None:
        return "-"
    return f"{ci['diff']:+.3f} [{ci['lo']:+.3f}, {ci['hi']:+.3f}]"
