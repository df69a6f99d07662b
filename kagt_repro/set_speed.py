"""Issue 49, a direction: a set head that reads each pedestrian in units of its own speed
(``SetConfig.speed_norm``) and training copies sped up (``SetConfig.copy_speed``), screened
on validation at the recorded speed and on the val stress test (the val windows sped up,
``evaluation.health.stress_test``): docs/decisions.md, "Sets that travel between speeds".

``screen_cell(scene, seed, label)`` fits candidate ``label`` on the frozen committed KAGT rb
run of the cell and writes ``results/set_speed/<scene>-s<seed>-<label>.json``: the fit's
report (val curve, chosen epoch), the stress test (val best of 20 at speeds x1, x1.5, x2),
and the test numbers (shown, never used). ``choose`` applies the rule written before the runs.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT
from kagt_jax.evaluation.evaluate import SampleSetSource
from kagt_jax.evaluation.health import stress_split, stress_test
from kagt_jax.model.sample_set import SetConfig
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import fit_sample_set

OUT = REPO_ROOT / "results" / "set_speed"
RUNS = REPO_ROOT / "results" / "runs"
SCREEN_CELLS = (("eth", 0), ("hotel", 0), ("zara1", 0))
SCALES = (1.0, 1.5, 2.0)
MARGIN_M = 0.005  # how much worse than control at x1 a candidate may be (val ADE + FDE)
GAIN = 0.05  # how much better than control at x2 the chosen one must be (relative)
# (written when the defaults were the control's; sn_saug is today's SetConfig())
CANDIDATES = {
    "control": SetConfig(speed_norm=False, copy_speed=1.0),
    "sn": SetConfig(speed_norm=True, copy_speed=1.0),
    "saug": SetConfig(speed_norm=False, copy_speed=2.0),
    "sn_saug": SetConfig(speed_norm=True, copy_speed=2.0),
}


def run_folder(scene: str, seed: int, runs=RUNS) -> Path:
    return Path(runs) / f"{scene}-st_graph-a0.3-s{seed}-rb_tables"


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, runs=RUNS,
                data_root=None, log=print, set_cfg: SetConfig | None = None) -> dict:
    """Fit, stress and score one candidate on one cell (module docstring); a cell whose
    file exists is read, not fitted again. ``set_cfg``: another screening's candidate
    (``kagt_repro.set_copies``) instead of ``CANDIDATES[label]``."""
    from kagt_repro.forecaster import _test

    path = Path(out) / f"{scene}-s{seed}-{label}.json"
    if path.is_file():
        return json.loads(path.read_text())
    set_cfg = set_cfg or CANDIDATES[label]
    folder = run_folder(scene, seed, runs)
    cfg, variables = load_run_variables(folder)
    set_vars, rep = fit_sample_set(folder, set_cfg, data_root, log, run=(cfg, variables))
    src = SampleSetSource((cfg.model, variables), (set_vars, set_cfg))
    stress = stress_test(cfg, variables, stress_split(cfg, data_root), SCALES, source=src)
    test = _test(src, cfg, data_root)
    rec = {"scene": scene, "seed": seed, "label": label, "set": dataclasses.asdict(set_cfg),
           **{k: rep[k] for k in ("best_epoch", "val_ade", "val_fde", "history")},
           "stress": stress, "test": test, "commit": loaded_commit(), "run": folder.name}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1) + "\n")
    x2 = stress["scales"]["2"]
    log(f"{scene} s{seed} {label}: val {rep['val_ade']:.4f} / {rep['val_fde']:.4f}, x2 "
        f"{x2['ade']:.4f} / {x2['fde']:.4f}; test {test['ade']:.4f} / {test['fde']:.4f}")
    return rec


# kagt_plus's per-pedestrian test errors before the speed options (each run's
# sample_set_per_ped.npz at 09556d2, seeds 0-4, keys "s<seed>/<scene>/ade|fde"): the paired
# claims of the refitted sets are made against them.
PREVIOUS = OUT / "previous_per_ped.npz"
SEEDS = (0, 1, 2, 3, 4)


def previous_per_ped(seeds=SEEDS) -> dict:
    """``{seed: {scene: {"ade", "fde"}}}`` of ``PREVIOUS``."""
    from kagt_repro.forecaster import ALL_SCENES

    with np.load(PREVIOUS) as z:
        return {sd: {sc: {k: z[f"s{sd}/{sc}/{k}"].astype(np.float64) for k in ("ade", "fde")}
                     for sc in ALL_SCENES} for sd in seeds}


# The chosen head (sn_saug) refitted on every KAGT rb run, seeds 0-4 (at 6febbe6):
# ``sets.json`` (each set's sample_set.json less its curve) and ``per_ped/<run>.npz``.
REFIT = OUT / "refit"


def refit_per_ped(seeds=SEEDS) -> dict:
    """``{seed: {scene: {"ade", "fde"}}}`` of the refitted sets (``REFIT/per_ped``)."""
    from kagt_repro.forecaster import ALL_SCENES

    def one(sc, sd):
        with np.load(REFIT / "per_ped" / f"{run_folder(sc, sd).name}.npz") as z:
            return {k: z[k].astype(np.float64) for k in ("ade", "fde")}

    return {sd: {sc: one(sc, sd) for sc in ALL_SCENES} for sd in seeds}


def claims(seeds=SEEDS) -> list[dict]:
    """The refitted sets against the previous kagt_plus (the served sets), the paired
    bootstrap over seeds and pedestrians (``per_ped.judge``)."""
    from kagt_repro.per_ped import judge

    return judge((("the speed set beats kagt_plus", refit_per_ped(seeds),
                   previous_per_ped(seeds)),))


def refit_table(seeds=SEEDS) -> str:
    """Markdown: five-seed means per scene and AVG (test, best of 20) of the refitted sets
    and of the served kagt_plus sets, with the other metrics' means."""
    from kagt_repro.forecaster import ALL_SCENES

    sets = json.loads((REFIT / "sets.json").read_text())
    new = {(sc, sd): sets[run_folder(sc, sd).name]["test"] for sc in ALL_SCENES for sd in seeds}
    old = {(sc, sd): json.loads((run_folder(sc, sd) / "sample_set.json").read_text())["test"]
           for sc in ALL_SCENES for sd in seeds}
    keys = ("joint_ade", "joint_fde", "mean_ade", "kde_nll", "col1")
    lines = ["| model | " + " | ".join(ALL_SCENES) + " | AVG | joint ADE / FDE | K=1 ADE | "
             "KDE-NLL | Col-I (unpaired) |", "|---" * (len(ALL_SCENES) + 6) + "|"]
    for label, t in (("speed set (sn_saug)", new), ("kagt_plus (served)", old)):
        m = {k: np.mean([t[c][k] for c in t]) for k in ("ade", "fde", *keys)}
        per = [f"{np.mean([t[(sc, sd)]['ade'] for sd in seeds]):.3f} / "
               f"{np.mean([t[(sc, sd)]['fde'] for sd in seeds]):.3f}" for sc in ALL_SCENES]
        lines.append(f"| {label} | " + " | ".join(per) + f" | {m['ade']:.4f} / {m['fde']:.4f} "
                     f"| {m['joint_ade']:.3f} / {m['joint_fde']:.3f} | {m['mean_ade']:.3f} | "
                     f"{m['kde_nll']:.3f} | {m['col1']:.3f} |")
    return "\n".join(lines)


def _cells(out: Path = OUT) -> dict:
    got: dict = {}
    for p in sorted(Path(out).glob("*-s*-*.json")):
        r = json.loads(p.read_text())
        got.setdefault(r["label"], {})[(r["scene"], r["seed"])] = r
    return got


def _mean(rs, cells, scale: str) -> float:
    s = [rs[c]["stress"]["scales"][scale] for c in cells]
    return sum(x["ade"] + x["fde"] for x in s) / len(s)


def choose(out: Path = OUT, cells=SCREEN_CELLS) -> dict:
    """The rule: among the candidates whose mean val ADE + FDE at x1 over ``cells`` is at
    most control's + ``MARGIN_M``, the one of the lowest mean at x2 is chosen if it is at
    least ``GAIN`` below control's there; else control (today's head)."""
    got = {lab: rs for lab, rs in _cells(out).items() if all(c in rs for c in cells)}
    if "control" not in got:
        return {"chosen": None, "complete": sorted(got)}
    x1 = {lab: _mean(rs, cells, "1") for lab, rs in got.items()}
    x2 = {lab: _mean(rs, cells, "2") for lab, rs in got.items()}
    ok = [lab for lab in got if lab != "control" and x1[lab] <= x1["control"] + MARGIN_M]
    best = min(ok, key=x2.get, default=None)
    win = best is not None and x2[best] <= (1 - GAIN) * x2["control"]
    return {"x1": x1, "x2": x2, "eligible": ok, "best": best,
            "chosen": best if win else "control", "complete": sorted(got)}


def with_control(out: Path, label: str) -> dict:
    """``{label: {(scene, seed): record}}`` of the cells in ``out`` and, as ``label`` unless
    ``out`` has its own, this screening's ``control`` (another screening's baseline when it
    is today's ``SetConfig()``, whose fit has not changed: read, not fitted again)."""
    return {label: _cells(OUT)["control"], **_cells(out)}


def control_or_fit(scene: str, seed: int, label: str, control: str, out: Path,
                   candidates: dict, log=print) -> dict:
    """``screen_cell`` for another screening (``out``, ``candidates``), its ``control``
    read from this screening's cells (``with_control``)."""
    if label == control:
        return with_control(out, control)[control][(scene, seed)]
    return screen_cell(scene, seed, label, out=out, log=log, set_cfg=candidates[label])


def margin_choose(got: dict, control: str, cells=SCREEN_CELLS, margin: float = MARGIN_M):
    """The set search's rule on screened cells ``got`` (``with_control``'s form): the
    candidate of the lowest mean val ADE + FDE (x1) over ``cells`` is chosen if it is at
    least ``margin`` below ``control``'s; else ``control`` stays."""
    got = {lab: rs for lab, rs in got.items() if all(c in rs for c in cells)}
    x1 = {lab: _mean(rs, cells, "1") for lab, rs in got.items()}
    x2 = {lab: _mean(rs, cells, "2") for lab, rs in got.items()}
    best = min(x1, key=x1.get)
    ok = best != control and x1[best] <= x1[control] - margin
    return {"x1": x1, "x2": x2, "best": best, "chosen": best if ok else control,
            "complete": sorted(got)}


@dataclasses.dataclass(frozen=True)
class MarginScreening:
    """A screening of set heads against ``control`` (a label of ``candidates`` whose cells are
    this screening's ``control`` here): ``cells``, ``screen_cell``, ``choose`` (the lowest mean
    val ADE + FDE over the cells, chosen if at least ``margin`` below ``control``'s) and
    ``screen_table``, as the CLI reads them from a screening's module."""

    out: Path
    control: str
    candidates: dict
    margin: float = MARGIN_M

    def cells(self, out: Path | None = None) -> dict:
        return with_control(out or self.out, self.control)

    def screen_cell(self, scene: str, seed: int, label: str, out: Path | None = None,
                    log=print) -> dict:
        return control_or_fit(scene, seed, label, self.control, out or self.out,
                              self.candidates, log)

    def choose(self, out: Path | None = None, cells_=SCREEN_CELLS) -> dict:
        return margin_choose(self.cells(out), self.control, cells_, self.margin)

    def screen_table(self, out: Path | None = None) -> str:
        return screen_table(out or self.out, chooser=self.choose, cells=self.cells(out))


def screen_table(out: Path = OUT, chooser=None, cells=None) -> str:
    """Markdown of the cells (``cells``: ``{label: {(scene, seed): record}}``, default those
    in ``out``) and the rule's choice (``chooser(out)``, default ``choose``)."""
    got = _cells(out) if cells is None else cells
    lines = ["| candidate | cell | epoch | val x1 ADE / FDE | val x1.5 | val x2 | test ADE / FDE |",
             "|---|---|---|---|---|---|---|"]
    for lab in sorted(got):
        for (sc, sd), r in sorted(got[lab].items()):
            st = r["stress"]["scales"]
            f = lambda k, st=st: f"{st[k]['ade']:.4f} / {st[k]['fde']:.4f}"
            lines.append(f"| {lab} | {sc} s{sd} | {r['best_epoch']} | {f('1')} | {f('1.5')} | "
                         f"{f('2')} | {r['test']['ade']:.4f} / {r['test']['fde']:.4f} |")
    c = (chooser or choose)(out)
    if c.get("x1"):
        lines += ["", "Mean val ADE + FDE over the cells, x1 / x2: " + ", ".join(
            f"{k} {c['x1'][k]:.4f} / {c['x2'][k]:.4f}" for k in sorted(c["x1"]))
            + f". Chosen by the rule: **{c['chosen']}**."]
    return "\n".join(lines)


__all__ = ["CANDIDATES", "OUT", "PREVIOUS", "REFIT", "SCALES", "SCREEN_CELLS", "MarginScreening",
           "claims", "choose", "control_or_fit", "margin_choose", "previous_per_ped",
           "refit_per_ped", "refit_table", "screen_cell", "screen_table", "with_control"]
