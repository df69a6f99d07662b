"""Issue 49, a direction: the social set decoder (``SetConfig.social``, attention across a
window's pedestrians; ``SetConfig.joint_weight``, the joint best-of-K in the loss), screened
on validation (docs/decisions.md, "A social set decoder").

``screen_cell(scene, seed, label)`` fits candidate ``label`` on the frozen committed KAGT rb
run of the cell and writes ``results/set_social/<scene>-s<seed>-<label>.json``: the fit's
report, the val stress test (``set_speed``'s), the val split's per-agent and joint best of 20
and Col-I with the samples as they come and paired across pedestrians (``SetConfig.assign``,
rule 5: how kagt_plus is served), and the test numbers (shown, never used). ``control`` is
today's head fitted anew here (its val joint numbers are not in the earlier screenings).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT, run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate
from kagt_jax.evaluation.health import stress_split, stress_test
from kagt_jax.model.sample_set import SetConfig
from kagt_jax.provenance import loaded_commit
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import fit_sample_set, save_sample_set
from kagt_repro import set_speed

OUT = REPO_ROOT / "results" / "set_social"
SCREEN_CELLS = set_speed.SCREEN_CELLS
MARGIN_M = 0.005  # the set search's margin (per-agent val ADE + FDE)
JOINT_GAIN = 0.05  # how much lower the joint val ADE + FDE must be (relative)
CANDIDATES = {"control": SetConfig(), "social1": SetConfig(social=1),
              "social1_joint": SetConfig(social=1, joint_weight=0.5),
              "social1_joint2": SetConfig(social=1, joint_weight=2.0)}
VAL_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "col1")


def _val(src, cfg, data_root=None) -> dict:
    data_cfg = run_data_config(cfg)
    split = {cfg.scene: load_split(cfg.scene, "val", data_cfg, data_root)}
    res = evaluate({"m": src}, samples=20, seed=0, data_cfg=data_cfg, splits=split)
    s = res["models"]["m"]["scenes"][cfg.scene]
    return {k: float(s[k]) for k in VAL_KEYS}


def screen_cell(scene: str, seed: int, label: str, out: Path = OUT, runs=set_speed.RUNS,
                data_root=None, log=print) -> dict:
    """Fit, stress and score one candidate on one cell (module docstring); a cell whose file
    exists is read, not fitted again."""
    from kagt_repro.forecaster import _test

    path = Path(out) / f"{scene}-s{seed}-{label}.json"
    if path.is_file():
        return json.loads(path.read_text())
    set_cfg = CANDIDATES[label]
    folder = set_speed.run_folder(scene, seed, runs)
    cfg, variables = load_run_variables(folder)
    set_vars, rep = fit_sample_set(folder, set_cfg, data_root, log, run=(cfg, variables))
    src = SampleSetSource((cfg.model, variables), (set_vars, set_cfg))
    paired = SampleSetSource((cfg.model, variables),
                             (set_vars, dataclasses.replace(set_cfg, assign=True)))
    stress = stress_test(cfg, variables, stress_split(cfg, data_root), set_speed.SCALES,
                         source=src)
    rec = {"scene": scene, "seed": seed, "label": label, "set": dataclasses.asdict(set_cfg),
           **{k: rep[k] for k in ("best_epoch", "val_ade", "val_fde", "history")},
           "stress": stress, "val": _val(src, cfg, data_root),
           "val_paired": _val(paired, cfg, data_root), "test": _test(src, cfg, data_root),
           "test_paired": _test(paired, cfg, data_root), "commit": loaded_commit(),
           "run": folder.name}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rec, indent=1) + "\n")
    v, vp, t = rec["val"], rec["val_paired"], rec["test"]
    log(f"{scene} s{seed} {label}: val {v['ade']:.4f} / {v['fde']:.4f}, joint "
        f"{v['joint_ade']:.4f} / {v['joint_fde']:.4f} (paired {vp['joint_ade']:.4f} / "
        f"{vp['joint_fde']:.4f}), Col-I {v['col1']:.3f} (paired {vp['col1']:.3f}); test "
        f"{t['ade']:.4f} / {t['fde']:.4f}")
    return rec


def _mean(rs, cells, block: str, keys) -> float:
    return sum(sum(rs[c][block][k] for k in keys) for c in cells) / len(cells)


def choose(out: Path = OUT, cells=SCREEN_CELLS) -> dict:
    """The rule (written before the runs): ``agent`` = mean val per-agent ADE + FDE over
    ``cells``, ``joint`` = mean val joint ADE + FDE, a candidate's as its samples come,
    control's paired (as kagt_plus is served). (a) The candidate of the lowest ``agent`` is
    chosen if it is at least ``MARGIN_M`` below control's and its ``joint`` is not above
    control's; else (b) among the candidates whose ``agent`` is at most control's +
    ``MARGIN_M``, the one of the lowest ``joint`` is chosen if it is at least ``JOINT_GAIN``
    below control's; else control stays."""
    got = {lab: rs for lab, rs in set_speed._cells(out).items() if all(c in rs for c in cells)}
    if "control" not in got:
        return {"chosen": None, "complete": sorted(got)}
    agent = {lab: _mean(rs, cells, "val", ("ade", "fde")) for lab, rs in got.items()}
    joint = {lab: _mean(rs, cells, "val_paired" if lab == "control" else "val",
                        ("joint_ade", "joint_fde")) for lab, rs in got.items()}
    others = [lab for lab in got if lab != "control"]
    chosen, why = "control", "no candidate passes"
    best = min(others, key=agent.get, default=None)
    if best and agent[best] <= agent["control"] - MARGIN_M and joint[best] <= joint["control"]:
        chosen, why = best, "(a) per-agent"
    else:
        ok = [lab for lab in others if agent[lab] <= agent["control"] + MARGIN_M]
        bj = min(ok, key=joint.get, default=None)
        if bj and joint[bj] <= (1 - JOINT_GAIN) * joint["control"]:
            chosen, why = bj, "(b) joint"
    return {"agent": agent, "joint": joint, "chosen": chosen, "why": why,
            "complete": sorted(got)}


def screen_table(out: Path = OUT) -> str:
    got = set_speed._cells(out)
    lines = ["| candidate | cell | epoch | val ADE / FDE | val joint ADE / FDE | paired | "
             "Col-I (paired) | val x2 | test ADE / FDE | test joint (paired) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    two = lambda d, a="ade", b="fde": f"{d[a]:.4f} / {d[b]:.4f}"
    jt = lambda d: two(d, "joint_ade", "joint_fde")
    for lab in sorted(got):
        for (sc, sd), r in sorted(got[lab].items()):
            v, vp, t, tp = r["val"], r["val_paired"], r["test"], r["test_paired"]
            cols = [lab, f"{sc} s{sd}", str(r["best_epoch"]), two(v), jt(v), jt(vp),
                    f"{v['col1']:.3f} ({vp['col1']:.3f})", two(r["stress"]["scales"]["2"]),
                    two(t), f"{jt(t)} ({jt(tp)})"]
            lines.append("| " + " | ".join(cols) + " |")
    c = choose(out)
    if c.get("agent"):
        lines += ["", "Mean over the cells, val per-agent ADE + FDE / joint ADE + FDE "
                  "(control's joint paired): " + ", ".join(
                      f"{k} {c['agent'][k]:.4f} / {c['joint'][k]:.4f}" for k in sorted(c["agent"]))
                  + f". Chosen by the rule: **{c['chosen']}** ({c['why']})."]
    return "\n".join(lines)


# The chosen decoder refitted on every KAGT rb run, seeds 0-4, for the five-seed tables and
# the paired claims against the served kagt_plus (``refit_cell``): ``<run>.json`` (the fit's
# report less its curve, test numbers as the samples come and paired), ``per_ped/<run>.npz``
# (each test pedestrian's best-of-20 ADE / FDE) and ``sets/<run>/`` (sample_set.npz / .json:
# the fitted decoder, loadable by ``load_sample_set``).
REFIT = OUT / "refit"
REFIT_SEEDS = (0, 1, 2, 3, 4)


def refit_cell(scene: str, seed: int, label: str = "social1", out: Path = REFIT,
               runs=set_speed.RUNS, data_root=None, log=print) -> dict:
    """Fit candidate ``label`` on the committed KAGT rb run of ``(scene, seed)`` and write
    ``REFIT``'s three files for it (a cell whose json exists is read, not fitted again)."""
    from kagt_repro.forecaster import _test
    from kagt_repro.per_ped import write_set_per_ped

    folder = set_speed.run_folder(scene, seed, runs)
    path = Path(out) / f"{folder.name}.json"
    if path.is_file():
        return json.loads(path.read_text())
    set_cfg = CANDIDATES[label]
    cfg, variables = load_run_variables(folder)
    set_vars, rep = fit_sample_set(folder, set_cfg, data_root, log, run=(cfg, variables))
    src = SampleSetSource((cfg.model, variables), (set_vars, set_cfg))
    paired = SampleSetSource((cfg.model, variables),
                             (set_vars, dataclasses.replace(set_cfg, assign=True)))
    rec = {"scene": scene, "seed": seed, "label": label, "set": dataclasses.asdict(set_cfg),
           "run": folder.name, **{k: rep[k] for k in ("best_epoch", "val_ade", "val_fde")},
           "test": _test(src, cfg, data_root), "test_paired": _test(paired, cfg, data_root),
           "commit": loaded_commit()}
    write_set_per_ped(src, cfg, Path(out) / "per_ped" / f"{folder.name}.npz",
                      rec["test"]["ade"], f"{folder.name}:", "the evaluation", data_root)
    sets = Path(out) / "sets" / folder.name
    sets.mkdir(parents=True, exist_ok=True)
    save_sample_set(sets, set_vars, {**rep, "config": dataclasses.asdict(set_cfg)},
                    {"test": rec["test"], "commit": rec["commit"]})
    path.write_text(json.dumps(rec, indent=1) + "\n")
    t, tp = rec["test"], rec["test_paired"]
    log(f"refit {folder.name} {label}: val {rep['val_ade']:.4f} / {rep['val_fde']:.4f}; test "
        f"{t['ade']:.4f} / {t['fde']:.4f}, joint {t['joint_ade']:.4f} / {t['joint_fde']:.4f} "
        f"(paired {tp['joint_ade']:.4f} / {tp['joint_fde']:.4f})")
    return rec


def refit_per_ped(seeds=REFIT_SEEDS, out: Path = REFIT) -> dict:
    """``{seed: {scene: {"ade", "fde"}}}`` of the refitted decoders, for the seeds that have
    all five scenes."""
    from kagt_repro.forecaster import ALL_SCENES

    got = {}
    for sd in seeds:
        files = {sc: Path(out) / "per_ped" / f"{set_speed.run_folder(sc, sd).name}.npz"
                 for sc in ALL_SCENES}
        if all(f.is_file() for f in files.values()):
            got[sd] = {}
            for sc, f in files.items():
                with np.load(f) as z:
                    got[sd][sc] = {k: z[k].astype(np.float64) for k in ("ade", "fde")}
    return got


def refit_claims(seeds=REFIT_SEEDS, out: Path = REFIT) -> list[dict]:
    """The refitted decoder against the served kagt_plus sets (each run's
    ``sample_set_per_ped.npz``), the paired bootstrap over seeds and pedestrians."""
    from kagt_repro.per_ped import SET_PER_PED, judge, per_ped_files

    return judge((("the social decoder beats kagt_plus", refit_per_ped(seeds, out),
                   per_ped_files("rb", SET_PER_PED, seeds)),))


def refit_table(seeds=REFIT_SEEDS, out: Path = REFIT) -> str:
    """Markdown: over the seeds whose five scenes are all refitted, the test means per scene
    and AVG (best of 20) of the refitted decoder and of the served kagt_plus (its sets
    paired: ``sample_set.json``'s ``pairing.test``), with the joint numbers and Col-I."""
    from kagt_repro.forecaster import ALL_SCENES

    done = sorted(refit_per_ped(seeds, out))
    if not done:
        return "(no seed has all five scenes refitted yet)"
    new, old = {}, {}
    for sc in ALL_SCENES:
        for sd in done:
            f = set_speed.run_folder(sc, sd)
            new[(sc, sd)] = json.loads((Path(out) / f"{f.name}.json").read_text())
            old[(sc, sd)] = json.loads((f / "sample_set.json").read_text())["pairing"]["test"]
    rows = {"social decoder (as sampled)": {c: r["test"] for c, r in new.items()},
            "social decoder (paired)": {c: r["test_paired"] for c, r in new.items()},
            "kagt_plus (served, paired)": old}
    lines = [f"Seeds {', '.join(map(str, done))}; test, best of 20.", "",
             "| model | " + " | ".join(ALL_SCENES) + " | AVG | joint ADE / FDE | Col-I |",
             "|---" * (len(ALL_SCENES) + 4) + "|"]
    for label, t in rows.items():
        m = {k: np.mean([t[c][k] for c in t]) for k in ("ade", "fde", "joint_ade", "joint_fde",
                                                        "col1")}
        per = [f"{np.mean([t[(sc, sd)]['ade'] for sd in done]):.3f} / "
               f"{np.mean([t[(sc, sd)]['fde'] for sd in done]):.3f}" for sc in ALL_SCENES]
        lines.append(f"| {label} | " + " | ".join(per) + f" | {m['ade']:.4f} / {m['fde']:.4f} "
                     f"| {m['joint_ade']:.3f} / {m['joint_fde']:.3f} | {m['col1']:.3f} |")
    return "\n".join(lines)


__all__ = ["CANDIDATES", "OUT", "REFIT", "choose", "refit_cell", "refit_claims",
           "refit_per_ped", "refit_table", "screen_cell", "screen_table"]
