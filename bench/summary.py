#!/usr/bin/env python
"""docs/benchmarks.md from the committed benchmark files (bench/results/*.json).

    python bench/summary.py            # write docs/benchmarks.md
    python bench/summary.py --check    # exit 1 when it is not the render of the files

The one place the docs take speed figures from: each row names its JSON and the machine
that file records; the README, docs/guide.md and docs/decisions.md link here instead of
restating the numbers (older prose figures in docs/decisions.md are marked as earlier
measurements). A pure function of the files: the same files give the same bytes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results"
OUT = REPO / "docs" / "benchmarks.md"

# Where a file does not record its CPU: the machine it was measured on (git log of the file).
UNRECORDED = "2-core x86_64 dev box of 2026-12-15/16 (an Intel Xeon; the file records no CPU)"


def _machine(d: dict) -> str:
    cpu = d.get("cpu")
    if not cpu:
        return UNRECORDED
    return f"{cpu}, {d['machine']}" if d.get("machine") else cpu


def rows(res: dict) -> list[tuple[str, str, str, str, str]]:
    """``(figure, value, goal, command, machine)`` per benchmark figure found."""
    out = []
    ts = res.get("train_speed")
    if ts:
        cmd = "`python bench/train_speed.py --epochs 3 --sweep 4x3`"
        for v, goal in (("st_graph", "1.5 s (issue 34)"), ("base", "0.45 s (issue 34)")):
            if v in ts.get("solo", {}):
                at = f", at {ts['commit']}" if ts.get("commit") else ""
                nd = ts["solo"][v].get("devices", 1)
                dev = "one device" if nd == 1 else f"{nd} devices"
                out.append((f"{v} hotel epoch with validation, one process, {dev}{at}",
                            f"{ts['solo'][v]['epoch_val_s']:.2f} s", goal, cmd, _machine(ts)))
        sw = ts.get("sweep")
        if sw:
            out.append((f"{sw['members']}-member {sw['variant']} sweep ({sw['mode']}), wall per "
                        "epoch / one member solo on one device",
                        f"{sw['epoch_s']:.1f} s / {sw['solo_epoch_s']:.2f} s = "
                        f"{sw['ratio']:.1f}x", "5x (issue 34)", cmd, _machine(ts)))
    sv = (res.get("sweep_vmap") or {}).get("sweep")
    if sv:
        form = f", TXP-CNN as {sv['conv']}" if sv.get("conv") else ""
        out.append((f"{sv['members']}-member {sv['variant']} sweep ({sv['mode']}{form}), per "
                    "epoch / one member solo", f"{sv['epoch_s']:.1f} s / "
                    f"{sv['solo_epoch_s']:.2f} s = {sv['ratio']:.1f}x", "10x (issue 52)",
                    "`python bench/train_speed.py --epochs 3 --variants st_graph --sweep 4x3 "
                    "--sweep-mode vmap`", _machine(res["sweep_vmap"])))
    ca = res.get("code_ab", {})
    for name, what, keys, cmd in (
            ("packing_ab", "bucketed -> packed rows",
             ("buckets_s", "rows_s", "ratio_rows_over_buckets"), "`python bench/packing_ab.py`"),
            ("data_parallel", "one -> two CPU devices",
             ("one_device_s", "two_devices_s", "ratio_two_over_one"),
             "`python bench/data_parallel.py`"),
            ("code_ab", f"{ca.get('a')} -> {ca.get('b')}", ("a_s", "b_s", "ratio_b_over_a"),
             f"`python bench/code_ab.py {ca.get('a')} {ca.get('b')} --epochs {ca.get('epochs')}`")):
        ab = res.get(name)
        for v, r in (ab or {}).get("variants", {}).items():
            a_s, b_s, ratio = (r[k] for k in keys)
            out.append((f"{v} hotel epoch with validation, {what}, epochs alternating in one "
                        "process", f"{a_s:.2f} -> {b_s:.2f} s ({ratio:.2f}x)", "-", cmd,
                        _machine(ab)))
    ep = res.get("epoch_profile")
    if ep and "st_graph" in ep.get("variants", {}):
        v = ep["variants"]["st_graph"]
        pr = v["programs"]
        cmd = "`python bench/epoch_profile.py`"
        out.append(("share of padded pedestrian slots that hold a pedestrian (hotel, st_graph)",
                    f"{100 * v['padding']['real']:.0f}% of {v['padding']['slots']} in "
                    f"{v['padding']['micro_batches']} micro-batches", "-", cmd, _machine(ep)))
        if "nll" in pr and "nll+mmd" in pr:
            out.append(("st_graph epoch with validation, NLL alone / NLL + MMD",
                        f"{pr['nll']['epoch_val_s']:.2f} / {pr['nll+mmd']['epoch_val_s']:.2f} s",
                        "-", cmd, _machine(ep)))
    ev = res.get("eval_speed")
    if ev:
        cmd = "`python bench/eval_speed.py`"
        what = ev.get("metrics", "every metric of its day")
        out.append(("`bin/eval.py --weights social-stgcnn --scene all`, whole process, cold / "
                    f"warm compile cache ({what})",
                    f"{ev['cold_s']:.1f} / {ev['warm_s']:.1f} s", "20 / 6 s (issue 31)", cmd,
                    _machine(ev)))
        out.append(("the same evaluation in process (compiled, data loaded)",
                    f"{ev['in_process_s']:.2f} s", "5 s", cmd, _machine(ev)))
    ps = res.get("predict_speed")
    if ps:
        out.append((f"`Predictor.predict`, {ps['model']}, {ps['samples']} samples, worst "
                    "median over 1-16 pedestrians", f"{ps['worst_median_ms_n_le_16']:.2f} ms",
                    "-", "`python bench/predict_speed.py`", _machine(ps)))
    fc = res.get("forecaster_cost")
    if fc:
        cmd = "`python bench/forecaster_cost.py`"
        pr = fc["params"]
        out.append(("parameters: social-stgcnn / kagt / kagt_plus (its KAGT + the set head)",
                    f"{pr['social-stgcnn']:,} / {pr['kagt']:,} / {pr['kagt_plus']:,}", "-", cmd,
                    _machine(fc)))
        for r in fc["rows"]:
            goal = "kagt_plus 5 ms (issue 49)" if r["n"] == 50 else "-"
            out.append((f"`Predictor.predict`, one window of {r['n']} pedestrians, 20 samples, "
                        f"warm ({fc['scene']}): social-stgcnn / kagt / kagt_plus",
                        f"{r['social-stgcnn']:.1f} / {r['kagt']:.1f} / {r['kagt_plus']:.1f} ms",
                        goal, cmd, _machine(fc)))
            # kagt's time includes its own Gaussian sampler, which kagt_plus does not run:
            # "set" (unpaired kagt_plus minus kagt) can be below 0
            out.append((f"kagt_plus at {r['n']} pedestrians: unpaired / its pairing (paired -"
                        " unpaired); kagt_plus unpaired - kagt (the set head against KAGT's "
                        "own sampler)",
                        f"{r['kagt_plus unpaired']:.1f} / {r['pairing']:.1f} ms; "
                        f"{r['set']:+.1f} ms", "-", cmd, _machine(fc)))
        for scene, sec in fc.get("fit_s", {}).items():
            out.append((f"the learned set's fit on {scene} (features, 20 epochs)",
                        f"{sec:.0f} s", "-", cmd, _machine(fc)))
    pl = res.get("pairing_latency")
    if pl:
        for r in pl["rows"]:
            v = [k for k in r if isinstance(r[k], dict)]  # the variants; "pairing ms": theirs
            own = (f"; the pairing itself {r['pairing ms']:.1f} ms" if "pairing ms" in r
                   else "")
            out.append((f"kagt_plus `Predictor.predict` at {r['n']} pedestrians: "
                        + " / ".join(v) + ("; paired - unpaired" if own else ""),
                        " / ".join(f"{r[k]['ms']:.1f}" for k in v) + " ms" + own,
                        "pairing 5 ms (issue 54)" if r["n"] == 100 else "-",
                        f"`python bench/pairing_latency.py --calls {pl['calls']}`",
                        _machine(pl)))
    cc = res.get("compile_cache")
    if cc:
        by = {r["case"]: r for r in cc["rows"]}
        if "cold" in by and "same again" in by:
            out.append(("smoke training run, new process: empty / warm compile cache",
                        f"{by['cold']['wall_s']:.1f} / {by['same again']['wall_s']:.1f} s", "-",
                        "`python bench/compile_cache.py`", _machine(cc)))
    return out


def render(res: dict) -> str:
    lines = ["# Benchmarks", "",
             "Written by `python bench/summary.py` from `bench/results/*.json`; do not edit by "
             "hand. Each figure is the last committed run of its command, on the machine named "
             "beside it: rerun the command with `--json bench/results/<name>.json` and then "
             "`python bench/summary.py` to replace it. Tests never assert wall time; these "
             "scripts are how the speed goals are checked. Figures on different machines do "
             "not compare: a machine named \"AMD EPYC\" alone is from a file written before "
             "2026-12-24, when the benchmarks recorded the model name only, and this project "
             "has had at least two boxes of that name, a Zen 3 with AVX2 only (CPU family 25) "
             "and a Zen 5 with AVX-512 (family 26); newer files name the family, model and "
             "ISA.", "",
             "| figure | value | goal | command | machine |", "|---|---|---|---|---|"]
    for r in rows(res):
        lines.append("| " + " | ".join(r) + " |")
    return "\n".join(lines) + "\n"


def load(root: Path = RESULTS) -> dict:
    return {f.stem: json.loads(f.read_text()) for f in sorted(Path(root).glob("*.json"))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true")
    a = p.parse_args(argv)
    text = render(load())
    if a.check:
        same = OUT.is_file() and OUT.read_text() == text
        print(f"{OUT}: {'up to date' if same else 'differs from the render of bench/results'}")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
