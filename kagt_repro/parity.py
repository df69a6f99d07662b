"""The training-parity report: committed Base runs against the reference runs' curves.

Reads ``results/runs/<scene>-base-a0-s<seed>/`` (``metrics.jsonl``, ``result.json``) and
``shared/reference/social_stgcnn/curves.json``; writes a markdown table and, with matplotlib,
one PNG of validation curves per scene.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT, ModelConfig
from kagt_jax.evaluation.evaluate import evaluate
from kagt_jax.model.weights import default_weights_dir, load_social_stgcnn
from kagt_repro.results import provenance

# The paper's Base (Social-STGCNN) row of Table 1, ADE/FDE per scene (earlier weights).
PAPER_BASE = {"eth": (0.64, 1.11), "hotel": (0.49, 0.85), "univ": (0.44, 0.79),
              "zara1": (0.34, 0.53), "zara2": (0.30, 0.48)}
# The paper's KAGT ("Proposed") row of Table 1.
PAPER_KAGT = {"eth": (0.60, 1.11), "hotel": (0.37, 0.58), "univ": (0.47, 0.80),
              "zara1": (0.33, 0.52), "zara2": (0.29, 0.55)}
TAIL = (200, 250)  # epochs whose validation NLL gives the median and spread


def reference_curves(path=None) -> dict:
    path = Path(path) if path else default_weights_dir() / "curves.json"
    return json.loads(path.read_text())["scenes"]


def read_run(folder) -> dict:
    folder = Path(folder)
    rows = [json.loads(x) for x in (folder / "metrics.jsonl").read_text().splitlines() if x]
    out = {"val": np.array([r["val_loss"] for r in rows]),
           "train": np.array([r["train_nll"] for r in rows]),
           "result": json.loads((folder / "result.json").read_text())}
    if rows and "val_loss_recompute" in rows[0]:
        out["val_re"] = np.array([r["val_loss_recompute"] for r in rows])
    return out


def tail_stats(v: np.ndarray) -> tuple[float, float]:
    t = v[TAIL[0]:TAIL[1]]
    return float(np.median(t)), float(np.std(t))


def released_test(scenes, samples=20, seed=0) -> dict:
    """Per-agent best-of-K of the released weights (this repo's evaluation)."""
    base = ModelConfig(variant="base", reshape="reference")
    res = evaluate({"r": lambda s: (base, load_social_stgcnn(s))}, scenes, samples=samples,
                   seed=seed)
    return {s: (v["ade"], v["fde"]) for s, v in res["models"]["r"]["scenes"].items()}


def _pm(xs, fmt="{:.2f}"):
    xs = np.asarray(xs, dtype=float)
    if len(xs) == 1:
        return fmt.format(xs[0])
    return f"{fmt.format(xs.mean())} ± {fmt.format(xs.std(ddof=1))}"


def parity_report(specs, results_root="results/runs", figures="docs/figures",
                  plot: bool = True) -> str:
    """Markdown: per scene the best validation NLL of each seed vs the reference run, the
    median / sd over epochs 200-249, test per-agent best-of-20 ADE/FDE (mean ± sd over
    seeds) vs the released weights and the paper; then the same under recomputed BatchNorm
    statistics where the runs logged them."""
    ref = reference_curves()
    by_scene: dict = {}
    for s in specs:
        f = Path(results_root) / s.name
        if (f / "result.json").is_file():
            by_scene.setdefault(s.scene, []).append((s.seed, read_run(f)))
    scenes = [s for s in dict.fromkeys(sp.scene for sp in specs) if s in by_scene]
    if not scenes:
        return "no finished runs under " + str(results_root) + "\n"
    rel = released_test(scenes)
    kagt = specs[0].cfg().model.variant == "st_graph"
    paper, pname = (PAPER_KAGT, "paper KAGT") if kagt else (PAPER_BASE, "paper Base")
    lines = [
        "| scene | seeds | best val NLL per seed | mean | reference | gap | median 200-249 "
        f"(ref) | sd 200-249 per seed (ref) | test ADE/FDE ours | released | {pname} |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    re_lines = []
    for sc in scenes:
        runs = sorted(by_scene[sc], key=lambda x: x[0])
        r = ref[sc]
        best = [float(x["val"].min()) for _, x in runs]
        meds, sds = zip(*[tail_stats(x["val"]) for _, x in runs], strict=True)
        rmed, rsd = tail_stats(np.asarray(r["val_nll"]))
        ade = [x["result"]["ade"] for _, x in runs]
        fde = [x["result"]["fde"] for _, x in runs]
        seeds = ",".join(str(s) for s, _ in runs)
        lines.append(
            f"| {sc} | {seeds} | {' / '.join(f'{b:.3f}' for b in best)} | {np.mean(best):.3f} "
            f"| {r['best_val_nll']:.3f} | {np.mean(best) - r['best_val_nll']:+.3f} "
            f"| {np.mean(meds):.3f} ({rmed:.3f}) | {' / '.join(f'{x:.3f}' for x in sds)} "
            f"({rsd:.3f}) | {_pm(ade)} / {_pm(fde)} | {rel[sc][0]:.2f}/{rel[sc][1]:.2f} "
            f"| {paper[sc][0]:.2f}/{paper[sc][1]:.2f} |")
        if all("val_re" in x for _, x in runs):
            bre = [float(x["val_re"].min()) for _, x in runs]
            sre = [tail_stats(x["val_re"])[1] for _, x in runs]
            mre = [tail_stats(x["val_re"])[0] for _, x in runs]
            if all("recompute" in x["result"] for _, x in runs):
                ra = [x["result"]["recompute"]["ade"] for _, x in runs]
                rf = [x["result"]["recompute"]["fde"] for _, x in runs]
                test_re = f"{_pm(ra)} / {_pm(rf)}"
            else:
                test_re = "-"
            re_lines.append(f"| {sc} | {' / '.join(f'{b:.3f}' for b in bre)} | "
                            f"{np.mean(bre):.3f} | {np.mean(bre) - r['best_val_nll']:+.3f} | "
                            f"{np.mean(mre):.3f} | {' / '.join(f'{x:.3f}' for x in sre)} | "
                            f"{test_re} |")
    prov = provenance()
    head = (f"# Training parity: {specs[0].cfg().model.variant} against the reference "
            "Social-STGCNN runs\n\nWritten by `python scripts/parity_study.py report` from "
            "`results/runs/` (runs made on the 2-core x86_64 dev box, CPU, jax "
            f"{prov['jax']}; see each `result.json`). \"reference\": the reference run behind "
            "the released weights of that scene (`curves.json`); \"released\": those weights "
            "scored by this repo, per-agent best of 20, seed 0. Best validation NLL selects "
            "the checkpoint; test numbers are reported, never used to choose.\n\n")
    out = head + "\n".join(lines) + "\n"
    if re_lines:
        out += ("\nThe same runs, validation NLL under BatchNorm statistics recomputed from "
                "512 fixed training windows (`train.also_recompute`); the test column is the "
                "checkpoint that this criterion selects (`best_recompute.npz`):\n\n"
                "| scene | best per seed | mean | gap to reference | median 200-249 "
                "| sd 200-249 per seed | test ADE/FDE |\n|---|---|---|---|---|---|---|\n"
                + "\n".join(re_lines) + "\n")
    if plot:
        label = specs[0].cfg().model.variant if specs else "base"
        paths = plot_curves(by_scene, ref, figures, label)
        out += "\n" + "\n".join(f"![{Path(p).stem}]({_rel(p)})" for p in paths) + "\n"
    return out


def _rel(p) -> str:
    p = Path(p).resolve()
    try:
        return str(p.relative_to(REPO_ROOT / "docs"))
    except ValueError:
        return str(p)


def plot_curves(by_scene: dict, ref: dict, figures="docs/figures", label="base") -> list[str]:
    """One PNG per scene: our validation NLL per seed against the (Base) reference run's."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    Path(figures).mkdir(parents=True, exist_ok=True)
    paths = []
    for sc, runs in by_scene.items():
        fig, ax = plt.subplots(figsize=(7, 3.6), dpi=110)
        ax.plot(ref[sc]["val_nll"], color="black", lw=1.4, label="reference run (val)")
        for seed, x in sorted(runs, key=lambda t: t[0]):
            ax.plot(x["val"], lw=0.9, alpha=0.8, label=f"ours seed {seed} (val)")
        lo = min(min(ref[sc]["val_nll"]), min(float(x["val"].min()) for _, x in runs))
        ax.set_ylim(lo - 0.1, 0.5)
        ax.set_xlabel("epoch")
        ax.set_ylabel("validation NLL (per window)")
        ax.set_title(f"{label} on {sc}: validation NLL, ours vs the reference Base run")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        fig.tight_layout()
        p = Path(figures) / (f"parity_{sc}.png" if label == "base" else f"parity_{label}_{sc}.png")
        fig.savefig(p)
        plt.close(fig)
        paths.append(str(p))
    return paths
