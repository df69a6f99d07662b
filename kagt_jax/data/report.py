"""The data report: what was read from each file, which tracks were kept, and why not.

``split_report(name, files, stats)`` aggregates the per-file ``stats`` of
``kagt_jax.data.windows.window_file`` into ``{"name", "files": [...], "total": {...},
"warnings": [...]}``; ``summary_line`` is its one line (printed by ``bin/eval.py`` and
``bin/train.py`` for every split they load), ``format_report`` the full table
(``python bin/data.py report PATH...``). ``report_paths`` builds reports for files, split
folders, scene folders or data roots without the cache and without requiring a window.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path

from kagt_jax.config import DataConfig
from kagt_jax.data.convert import describe
from kagt_jax.data.files import file_windows
from kagt_jax.data.layout import SPLITS, _splits_in, collect_files, scene_names, split_files
from kagt_jax.data.readers import DataWarning
from kagt_jax.data.trajnet import SCENE_DROP_REASONS
from kagt_jax.data.windows import DROP_REASONS

# Warn when more than this fraction of the tracks with at least a window's frames is dropped.
DROP_WARN_FRACTION = 0.25
SECONDS_PER_STEP = 0.4  # what the models assume between consecutive frames (ETH/UCY)


def _pct(a: int, b: int) -> str:
    return f"{100.0 * a / b:.0f}%" if b else "-"


def _steps_text(steps: dict) -> str:
    """``{step: count}`` -> ``"10"`` or ``"10 (1141x), 60 (3x), 420 (1x), ..."``."""
    items = sorted(steps.items(), key=lambda kv: -kv[1])
    if len(items) == 1:
        return items[0][0]
    return ", ".join(f"{k} ({v}x)" for k, v in items[:3]) + (
        ", ..." if len(items) > 3 else "")


def _file_warnings(fname: str, st: dict, majority: float | None) -> list[str]:
    out = []
    steps, step = st["frame_steps"], st["step"]
    odd = {k: v for k, v in steps.items()
           if step and (float(k) < step or abs(float(k) / step - round(float(k) / step)) > 1e-6)}
    if odd:  # larger multiples of the step are empty stretches: normal (ETH/UCY has them)
        out.append(f"{fname}: mixed frame steps: {_steps_text(steps)}; {sum(odd.values())} of "
                   f"{sum(steps.values())} steps between consecutive frame ids are not a "
                   f"multiple of {step:g}, and a window spans 20 frame ids whatever their "
                   "spacing")
    wide = {k: v for k, v in st["track_steps"].items() if step and float(k) > step + 1e-9}
    if wide:
        n = sum(wide.values())
        out.append(f"{fname}: {n} of {st['pedestrians']} tracks step by "
                   f"{', '.join(sorted(wide, key=float))} between their own frame ids, more than "
                   f"the file's frame step {step:g} (interleaved frame ids?): a track is cut at "
                   f"every frame id it misses ({st['dropped']['gaps']} tracks dropped for gaps)")
    if majority is not None and step is not None and step != majority:
        out.append(f"{fname}: frame step {step:g} differs from the other files' {majority:g}")
    return out


def split_report(name: str, files: Sequence[str], stats: Sequence[dict],
                 cfg: DataConfig | None = None) -> dict:
    """The report of one split (see the module docstring); ``files[i]`` has ``stats[i]``."""
    cfg = cfg or DataConfig()
    keys = ("rows", "pedestrians", "kept", "windows", "ped_windows")
    total = {k: int(sum(s[k] for s in stats)) for k in keys}
    total["dropped"] = {r: int(sum(s["dropped"][r] for s in stats)) for r in DROP_REASONS}
    by_step: dict[float, int] = {}
    for s in stats:
        if s["step"] is not None:
            by_step[s["step"]] = by_step.get(s["step"], 0) + s["frames"]
    majority = max(by_step, key=by_step.get) if by_step else None
    total["step"] = majority
    total["steps"] = sorted(by_step)
    warn = []
    for f, s in zip(files, stats, strict=True):
        warn += _file_warnings(Path(f).name, s, majority if len(stats) > 1 else None)
    if any("scenes" in s for s in stats):  # TrajNet++ files: one window per usable scene
        total["scenes"] = int(sum(s.get("scenes", 0) for s in stats))
        total["dropped_scenes"] = {r: int(sum(s.get("dropped_scenes", {}).get(r, 0)
                                              for s in stats)) for r in SCENE_DROP_REASONS}
        for f, s in zip(files, stats, strict=True):
            first = s.get("first_dropped_scene")
            if first:
                n = sum(s["dropped_scenes"].values())
                why = ", ".join(f"{k} {v}" for k, v in s["dropped_scenes"].items() if v)
                warn.append(f"{Path(f).name}: {n} of its {s['scenes']} scenes not used ({why});"
                            f" the first, scene {first['id']}: "
                            f"{SCENE_DROP_REASONS[first['reason']]}")
    # Tracks shorter than a window can never be in one (ETH/UCY drops 27-90% of its tracks
    # so); the warning is for tracks long enough that were lost to gaps or to being alone.
    long = total["pedestrians"] - total["dropped"]["short"]
    lost = total["dropped"]["gaps"] + total["dropped"]["alone"]
    if long and lost > DROP_WARN_FRACTION * long:
        why = ", ".join(f"{total['dropped'][r]} {DROP_REASONS[r]}" for r in ("gaps", "alone")
                        if total["dropped"][r])
        warn.append(f"{name}: {lost} of the {long} tracks long enough for a window "
                    f"({_pct(lost, long)}) dropped: {why}")
    return {"name": name, "files": [dict(s, file=str(f)) for f, s in zip(files, stats,
                                                                        strict=True)],
            "total": total, "warnings": warn, "seq_len": cfg.obs_len + cfg.pred_len,
            "min_peds": cfg.min_peds, "conversion": describe(cfg)}


def summary_line(rep: dict) -> str:
    """One line: files, rows, tracks kept and dropped (by reason), windows, the frame step."""
    t = rep["total"]
    d = t["dropped"]
    nd = sum(d.values())
    why = ", ".join(f"{k} {v}" for k, v in d.items() if v)
    step = "-" if t["step"] is None else f"{t['step']:g}"
    if len(t["steps"]) > 1:
        step += " (files differ: " + ", ".join(f"{s:g}" for s in t["steps"]) + ")"
    nf = len(rep["files"])
    scenes = ""
    if "scenes" in t:  # TrajNet++: say how many scenes were used and why the others not
        ds = t["dropped_scenes"]
        nds = sum(ds.values())
        scenes = (f"; {t['scenes']} scenes: {t['scenes'] - nds} used, {nds} not used"
                  + (" (" + ", ".join(f"{k} {v}" for k, v in ds.items() if v) + ")"
                     if nds else ""))
    return (f"data {rep['name']}: {nf} file{'s' if nf != 1 else ''}, {t['rows']} rows, "
            f"{t['pedestrians']} tracks: {t['kept']} kept, {nd} dropped"
            + (f" ({why})" if nd else "") + scenes
            + f"; {t['windows']} windows, {t['ped_windows']} pedestrian-windows; frame step "
            f"{step}")


def format_report(rep: dict) -> str:
    """The full report: a row per file, the total, the reasons and the warnings."""
    cols = ("rows", "tracks", "frames", "step(s)", "kept", "short", "gaps", "alone",
            "windows", "ped-windows")
    rows = []
    for f in rep["files"]:
        d = f["dropped"]
        rows.append((Path(f["file"]).name, f["rows"], f["pedestrians"], f["frames"],
                     _steps_text(f["frame_steps"]) or "-", f["kept"], d["short"], d["gaps"],
                     d["alone"], f["windows"], f["ped_windows"]))
    t = rep["total"]
    d = t["dropped"]
    rows.append(("total", t["rows"], t["pedestrians"], sum(f["frames"] for f in rep["files"]),
                 ", ".join(f"{s:g}" for s in t["steps"]) or "-", t["kept"], d["short"],
                 d["gaps"], d["alone"], t["windows"], t["ped_windows"]))
    w0 = max(4, *(len(str(r[0])) for r in rows))
    widths = [max(len(c), *(len(str(r[i + 1])) for r in rows)) for i, c in enumerate(cols)]
    line = lambda r: f"{str(r[0]):<{w0}}" + "".join(
        f"  {str(v):>{w}}" for v, w in zip(r[1:], widths, strict=True))
    head = line(("file",) + cols)
    out = [f"data report: {rep['name']} ({len(rep['files'])} file(s); windows of "
           f"{rep['seq_len']} frame ids with >= {rep['min_peds']} pedestrians present in all)",
           head, "-" * len(head)]
    out += [line(r) for r in rows[:-1]] + ["-" * len(head), line(rows[-1])]
    out.append("dropped tracks: short = " + DROP_REASONS["short"] + f" ({rep['seq_len']}); "
               "gaps = " + DROP_REASONS["gaps"] + "; alone = " + DROP_REASONS["alone"] + ".")
    if rep.get("conversion"):
        out.append(f"converted before windowing: {rep['conversion']}.")
    out.append(f"the models assume {SECONDS_PER_STEP:g} s between consecutive frame ids "
               "(ETH/UCY: frame step 10 at 25 fps); other rates: --frame-step K or --fps F.")
    if rep["warnings"]:
        out.append("warnings:")
        out += [f"  {w}" for w in rep["warnings"]]
    return "\n".join(out)


def report_files(files: Sequence[str | os.PathLike], name: str,
                 cfg: DataConfig | None = None) -> dict:
    """The report of ``files`` read afresh (no cache; a split without windows is fine)."""

    cfg = cfg or DataConfig()
    stats = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataWarning)
        for f in files:
            stats.append(file_windows(f, cfg)[3])
    rep = split_report(name, [str(f) for f in files], stats, cfg)
    rep["warnings"] = [str(w.message) for w in caught if issubclass(w.category, DataWarning)] \
        + rep["warnings"]
    return rep


def report_paths(paths: Sequence[str | os.PathLike], cfg: DataConfig | None = None) -> list:
    """Reports for each path: a data root (a report per scene and split), a scene folder (per
    split), or a file or folder of files (one report)."""

    out = []
    for p in map(Path, paths):
        if p.is_dir() and scene_names(p):
            for sc in scene_names(p):
                for sp in _splits_in(p / sc):
                    out.append(report_files(split_files(p, sc, sp), f"{sc}/{sp}", cfg))
        elif p.is_dir() and _splits_in(p):
            for sp in SPLITS:
                if (p / sp).is_dir():
                    out.append(report_files(split_files(p.parent, p.name, sp),
                                            f"{p.name}/{sp}", cfg))
        else:
            name = p.stem if p.is_file() else (
                f"{p.resolve().parent.name}/{p.name}" if p.name in SPLITS else p.name)
            out.append(report_files(collect_files([p]), name, cfg))
    return out


# The frame rate a file's speeds suggest: at 0.4 s a step, 90% of ETH/UCY's observed steps
# are under 0.44-0.99 m (the five test splits); a 25 fps file read as 2.5 fps gives a tenth.
RATE_P90_M = (0.15, 2.0)  # outside this, the steps say the rate is likely wrong
WALK_P90_M = 0.5  # a typical p90 at 0.4 s a step
COMMON_FPS = (1.0, 2.5, 5.0, 10.0, 12.5, 15.0, 25.0, 30.0, 50.0, 60.0)


def rate_hint(steps, name: str) -> str | None:
    """A warning when the step lengths ``steps`` (m, between consecutive frame ids of the
    same pedestrian) say the data is not 0.4 s a step: the suggested ``--fps`` (the common
    rate nearest to what a typical walker's p90 step would give); None when they look right
    or are too few to tell (under 20)."""
    import numpy as np

    steps = np.asarray(steps, np.float64)
    steps = steps[np.isfinite(steps)]
    if len(steps) < 20:
        return None
    p90 = float(np.percentile(steps, 90))
    if RATE_P90_M[0] <= p90 <= RATE_P90_M[1]:
        return None
    fps = (1.0 / SECONDS_PER_STEP) * WALK_P90_M / max(p90, 1e-9)
    fps = min(COMMON_FPS, key=lambda f: abs(np.log(f / fps)))
    return (f"{name}: 90% of the pedestrians' steps are under {p90:.3g} m, where walkers "
            f"{SECONDS_PER_STEP:g} s apart (what the models know) make about {WALK_P90_M:g} m: "
            f"the file is likely at about {fps:g} frames per second; if so, pass --fps "
            f"{fps:g} (or --frame-step K)")


def split_steps(split):
    """The observed step lengths ``[M]`` of a ``Split``'s real pedestrians (m)."""
    import numpy as np

    d = np.linalg.norm(split.rel[:, 1:8], axis=-1)  # [W, 7, N]: step 0 is zero by definition
    return d[np.broadcast_to(split.mask[:, None, :], d.shape) > 0]


def row_steps(rows):
    """The step lengths of ``rows [R, 4]`` (frame, ped, x, y) between consecutive frame ids
    of one pedestrian, at the file's most common frame step."""
    import numpy as np

    rows = np.asarray(rows, np.float64)
    rows = rows[np.lexsort((rows[:, 0], rows[:, 1]))]
    same = rows[1:, 1] == rows[:-1, 1]
    df = np.diff(rows[:, 0])[same]
    if len(df) == 0:
        return np.zeros(0)
    vals, counts = np.unique(df, return_counts=True)
    step = vals[np.argmax(counts)]
    d = np.linalg.norm(np.diff(rows[:, 2:4], axis=0)[same], axis=-1)
    return d[df == step]
