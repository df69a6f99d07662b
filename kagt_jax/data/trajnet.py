"""TrajNet++ ``.ndjson`` files: scenes in, windows out, predictions back as records.

A TrajNet++ file holds one JSON object per line: ``{"scene": {"id", "p", "s", "e", "fps",
"tag"}}`` (a scene: its primary pedestrian ``p`` from frame ``s`` to frame ``e``) and
``{"track": {"f", "p", "x", "y"}}`` (a position of pedestrian ``p`` at frame ``f``, metres).
Each scene becomes one window (docs/decisions.md, "TrajNet++ data"):

- its frames are the file's frame ids from ``s`` to ``e``; TrajNet++ scenes have 21 (9
  observed + 12 predicted), our models observe 8, so a window takes the scene's **last**
  ``seq_len`` = 20 frames: the first observed frame is dropped (the models see 8 positions,
  7 displacements, as on ETH/UCY);
- its pedestrians are the primary first, then every other track present in all of those
  frames in ascending id (a neighbour with a gap is left out, as ETH/UCY windows leave it
  out); a scene whose primary is not present in all of them is dropped, and so is one with
  fewer than ``seq_len`` frames;
- a scene is kept even if its primary is alone (TrajNet++ scores every scene), so
  ``min_peds`` does not apply to ``.ndjson`` files.

``Split.start_frame`` of such a window is the scene's ordinal in the file (the window of
scene ``k`` is found again with ``scene_members``). ``text_to_ndjson`` writes a text file's
windows as TrajNet++ scenes (primary: the window's first pedestrian by id), so that reading
the result gives the same windows; ``prediction_records`` writes predictions as TrajNet++
prediction tracks (``prediction_number``, ``scene_id``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from kagt_jax.data.readers import MAX_POSITION_M, DataError, read_trajectory_file
from kagt_jax.data.windows import window_file


def _number(v, path, lineno: int, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise DataError(f"{path}:{lineno}: {what} must be a number (got {v!r})")
    v = float(v)
    if not np.isfinite(v):
        raise DataError(f"{path}:{lineno}: {what} is not a finite number ({v})")
    return v


def read_ndjson(path: str | os.PathLike) -> tuple[np.ndarray, list[dict]]:
    """``(rows [R, 4] float64 frame, ped, x, y; scenes [{"id", "p", "s", "e", ...}])`` of a
    TrajNet++ file; a malformed line raises ``DataError`` naming the file and line."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise DataError(f"{path}: not UTF-8 text (byte {e.start})") from None
    rows, scenes = [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except ValueError as e:
            raise DataError(f"{path}:{lineno}: not a JSON object ({e.msg})") from None
        if not isinstance(obj, dict) or not ({"scene", "track"} & set(obj)):
            raise DataError(f"{path}:{lineno}: expected {{\"scene\": ...}} or "
                            "{\"track\": ...}")
        if "track" in obj:
            t = obj["track"]
            if not isinstance(t, dict) or not {"f", "p", "x", "y"} <= set(t):
                raise DataError(f"{path}:{lineno}: a track needs f, p, x and y")
            r = [_number(t[k], path, lineno, f"track {k}") for k in ("f", "p", "x", "y")]
            if max(abs(r[2]), abs(r[3])) > MAX_POSITION_M:
                raise DataError(f"{path}:{lineno}: position beyond {MAX_POSITION_M:g} m "
                                f"({r[2]:g}, {r[3]:g})")
            rows.append(r)
        else:
            s = obj["scene"]
            if not isinstance(s, dict) or not {"id", "p", "s", "e"} <= set(s):
                raise DataError(f"{path}:{lineno}: a scene needs id, p, s and e")
            for k in ("p", "s", "e"):
                _number(s[k], path, lineno, f"scene {k}")
            if s["e"] < s["s"]:
                raise DataError(f"{path}:{lineno}: scene {s['id']} ends (e={s['e']}) before "
                                f"it starts (s={s['s']})")
            scenes.append(s)
    if not rows:
        raise DataError(f"{path}: no track records")
    return np.asarray(rows, np.float64), scenes


def scene_members(rows: np.ndarray, scene: dict, seq_len: int = 20, frames=None):
    """``(frames [seq_len], ped ids [N], pos [N, seq_len, 2])`` of one scene's window, the
    primary first; or ``(None, reason, None)`` when the scene gives no window. ``frames``:
    the file's sorted unique frame ids (computed when not given)."""
    frames = np.unique(rows[:, 0]) if frames is None else frames
    fr = frames[(frames >= scene["s"]) & (frames <= scene["e"])]
    if len(fr) < seq_len:
        return None, "short", None
    fr = fr[-seq_len:]
    sel = rows[np.isin(rows[:, 0], fr)]
    ids, n = np.unique(sel[:, 1], return_counts=True)
    full = ids[n == seq_len]  # present in every frame (a track has one row per frame)
    p = float(scene["p"])
    if p not in full:
        return None, "primary", None
    members = np.concatenate([[p], full[full != p]])
    pos = np.zeros((len(members), seq_len, 2))
    for i, pid in enumerate(members):
        r = sel[sel[:, 1] == pid]
        pos[i] = r[np.argsort(r[:, 0]), 2:4]
    return fr, members, pos


# Why a TrajNet++ scene gives no window (the data report and bin/eval.py's data line).
SCENE_DROP_REASONS = {
    "short": "fewer than 20 frame ids between its start and its end",
    "primary": "its primary pedestrian (p) is not a track of the file present in all of "
               "the scene's last 20 frame ids",
}


def scene_windows(rows: np.ndarray, scenes: list[dict], seq_len: int = 20):
    """Like ``windows.window_file``: ``(pos [P, seq_len, 2], counts [W], starts [W] (scene
    ordinals), stats)`` with one window per usable scene."""
    _, _, _, stats = window_file(rows, seq_len, 1)  # the file's frame and track account
    pos_l, counts, starts, used = [], [], [], set()
    dropped_scenes = {"short": 0, "primary": 0}
    first_dropped = None
    frames = np.unique(rows[:, 0])
    for k, sc in enumerate(scenes):
        fr, members, pos = scene_members(rows, sc, seq_len, frames)
        if fr is None:
            dropped_scenes[members] += 1
            if first_dropped is None:
                first_dropped = {"id": sc["id"], "reason": members}
            continue
        pos_l.append(np.around(pos, 4))
        counts.append(len(members))
        starts.append(k)
        used.update(members.tolist())
    ids, n = np.unique(rows[:, 1], return_counts=True)
    unused = ~np.isin(ids, list(used))
    stats.update({
        "kept": int(len(used)),
        "dropped": {"short": int((unused & (n < seq_len)).sum()),
                    "gaps": int((unused & (n >= seq_len)).sum()), "alone": 0},
        "windows": len(counts),
        "ped_windows": int(sum(counts)),
        "scenes": len(scenes),
        "dropped_scenes": dropped_scenes,
        "first_dropped_scene": first_dropped,
    })
    pos = np.concatenate(pos_l) if pos_l else np.zeros((0, seq_len, 2))
    return (pos, np.asarray(counts, np.int64), np.asarray(starts, np.int64), stats)


def text_to_ndjson(src: str | os.PathLike, out: str | os.PathLike, seq_len: int = 20,
                   min_peds: int = 2, fps: float = 2.5) -> int:
    """Write a text file's windows (``window_file``) as a TrajNet++ file: every track row,
    then one scene per window (primary: its first pedestrian by id; ``s``/``e`` its first
    and last frame). Returns the number of scenes."""
    rows = read_trajectory_file(src)
    _, counts, starts, _ = window_file(rows, seq_len, min_peds)
    frames = np.unique(rows[:, 0])
    lines = []
    for r in rows[np.lexsort((rows[:, 1], rows[:, 0]))]:
        lines.append(json.dumps({"track": {"f": _num(r[0]), "p": _num(r[1]),
                                           "x": float(r[2]), "y": float(r[3])}}))
    for w, s in enumerate(starts):  # window_file orders a window's pedestrians by id
        fr = frames[s:s + seq_len]
        sel = rows[np.isin(rows[:, 0], fr)]
        ids, n = np.unique(sel[:, 1], return_counts=True)
        lines.append(json.dumps({"scene": {"id": w, "p": _num(ids[n == seq_len][0]),
                                           "s": _num(fr[0]), "e": _num(fr[-1]), "fps": fps,
                                           "tag": 0}}))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text("\n".join(lines) + "\n")
    return len(counts)


def _num(v: float):
    """An id or frame as JSON writes it: an int when whole."""
    return int(v) if float(v).is_integer() else float(v)


def prediction_records(path: str | os.PathLike, predict, obs_len: int = 8,
                       pred_len: int = 12, report=None) -> list[str]:
    """TrajNet++ prediction lines for every scene of ``path``: each scene's record, then for
    every sample ``k`` and every pedestrian of its window (primary first) a track per future
    frame, ``{"track": {"f", "p", "x", "y", "prediction_number": k, "scene_id"}}``.
    ``predict(observed [N, obs_len, 2], scene_ordinal) -> samples [K, N, pred_len, 2]``.
    A scene that gives no window is skipped and counted; ``report(line)`` gets one warning
    with the counts by reason and the first such scene."""
    rows, scenes = read_ndjson(path)
    seq_len = obs_len + pred_len
    out = []
    frames = np.unique(rows[:, 0])
    skipped: dict[str, int] = {}
    first = None
    for k, sc in enumerate(scenes):
        fr, members, pos = scene_members(rows, sc, seq_len, frames)
        if fr is None:  # counted and reported, never dropped without a word
            skipped[members] = skipped.get(members, 0) + 1
            first = first or (sc["id"], members)
            continue
        out.append(json.dumps({"scene": sc}))
        samples = np.asarray(predict(pos[:, :obs_len], k))
        for j in range(samples.shape[0]):
            for i, pid in enumerate(members):
                for t, f in enumerate(fr[obs_len:]):
                    out.append(json.dumps({"track": {
                        "f": _num(f), "p": _num(pid), "x": round(float(samples[j, i, t, 0]), 4),
                        "y": round(float(samples[j, i, t, 1]), 4), "prediction_number": j,
                        "scene_id": sc["id"]}}))
    if skipped and report is not None:
        why = ", ".join(f"{r} {n}" for r, n in skipped.items())
        report(f"warning: {path}: {sum(skipped.values())} of its {len(scenes)} scenes not "
               f"predicted ({why}); the first, scene {first[0]}: "
               f"{SCENE_DROP_REASONS[first[1]]}")
    return out
