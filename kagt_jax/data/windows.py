"""20-frame windows of one file, and the account of which tracks they keep.

A window is ``seq_len`` consecutive frame ids of the file (stride 1 over its sorted unique
frame ids); a pedestrian belongs to it only if present in all of its frames; it is kept if it
has at least ``min_peds`` such pedestrians (READING section 1, the reference's windowing).

Shapes: ``pos [P, seq_len, 2]`` pedestrian-windows (metres, rounded to 4 decimals),
``counts [W]`` pedestrians per window, ``starts [W]`` each window's first frame index.
"""

from __future__ import annotations

import numpy as np

DROP_REASONS = {
    "short": "fewer frames than a window",
    "gaps": "never in a window's frames without a gap",
    "alone": "never with another pedestrian",
}

STATS_KEYS = ("rows", "pedestrians", "frames", "frame_steps", "step", "track_steps", "kept",
              "dropped", "windows", "ped_windows")


def _mode(d: np.ndarray):
    if len(d) == 0:
        return None
    vals, counts = np.unique(d, return_counts=True)
    return float(vals[np.argmax(counts)])


def window_file(rows: np.ndarray, seq_len: int = 20, min_peds: int = 2):
    """``rows [R, 4]`` (frame, ped, x, y) -> ``(pos, counts, starts, stats)``.

    ``stats`` accounts for every track (pedestrian id) of the file: ``rows``,
    ``pedestrians``, ``frames`` (unique frame ids), ``frame_steps`` (``{step: count}`` between
    consecutive unique frame ids), ``step`` (the most common one), ``track_steps``
    (``{step: tracks}``, each track's most common step between its own frame ids), ``kept``
    (tracks in at least one window), ``dropped`` (``{reason: count}``, reasons in ``DROP_REASONS``:
    ``short`` has fewer than ``seq_len`` frames, ``gaps`` has enough frames but no
    ``seq_len`` consecutive frame ids, ``alone`` has such a stretch but never shares a window
    with ``min_peds - 1`` others), ``windows`` and ``ped_windows``.
    """
    frames = np.unique(rows[:, 0])
    fidx = np.searchsorted(frames, rows[:, 0])
    order = np.lexsort((fidx, rows[:, 1]))  # by pedestrian id, then frame
    ped = rows[order, 1]
    fi = fidx[order]
    xy = rows[order, 2:4]
    # Runs of consecutive frame indices of one pedestrian.
    brk = np.ones(len(ped), dtype=bool)
    brk[1:] = (ped[1:] != ped[:-1]) | (fi[1:] != fi[:-1] + 1)
    all_start = np.flatnonzero(brk)
    all_len = np.diff(np.append(all_start, len(ped)))
    ok = all_len >= seq_len
    run_start, run_len = all_start[ok], all_len[ok]
    n_win = run_len - seq_len + 1  # windows each long run covers
    r0 = np.repeat(run_start, n_win)
    off = np.arange(n_win.sum()) - np.repeat(np.cumsum(n_win) - n_win, n_win)
    first_row = r0 + off  # row (in sorted order) of the window's first frame
    s = fi[first_row]
    pid = ped[first_row]
    o2 = np.lexsort((pid, s))  # group by window start, ascending id inside
    first_row, s = first_row[o2], s[o2]
    starts, counts = np.unique(s, return_counts=True)
    keep_w = counts >= min_peds
    keep_p = np.repeat(keep_w, counts)
    first_row = first_row[keep_p]
    pos = xy[first_row[:, None] + np.arange(seq_len)[None, :]]
    pos = np.around(pos, decimals=4)

    # The account of the tracks.
    uids, n_frames = np.unique(ped, return_counts=True)
    longest = np.zeros(len(uids), dtype=np.int64)
    np.maximum.at(longest, np.searchsorted(uids, ped[all_start]), all_len)
    kept = np.isin(uids, ped[first_row])
    short = n_frames < seq_len
    gaps = ~short & (longest < seq_len)
    alone = (longest >= seq_len) & ~kept
    # Each track's own most common step between its consecutive frame ids.
    raw = rows[order, 0]
    same = ped[1:] == ped[:-1]
    d, who = np.diff(raw)[same], np.searchsorted(uids, ped[1:][same])
    pairs, n = np.unique(np.stack([who, d], axis=1), axis=0, return_counts=True)
    # Per track (pairs are sorted by track, then step), the step with the most counts; ties
    # go to the smallest step, as np.unique + argmax would.
    order = np.lexsort((pairs[:, 1], -n, pairs[:, 0]))
    first = order[np.r_[True, pairs[order[1:], 0] != pairs[order[:-1], 0]]] if len(n) else order
    vals, cnt = np.unique(pairs[first, 1], return_counts=True)
    own_steps = {f"{v:g}": int(c) for v, c in zip(vals, cnt, strict=True)}
    steps = np.diff(frames)
    vals, cnt = np.unique(steps, return_counts=True)
    stats = {
        "rows": int(len(rows)),
        "pedestrians": int(len(uids)),
        "frames": int(len(frames)),
        "frame_steps": {f"{v:g}": int(c) for v, c in zip(vals, cnt, strict=True)},
        "step": _mode(steps),
        "track_steps": own_steps,
        "kept": int(kept.sum()),
        "dropped": {"short": int(short.sum()), "gaps": int(gaps.sum()),
                    "alone": int(alone.sum())},
        "windows": int(keep_w.sum()),
        "ped_windows": int(len(first_row)),
    }
    return pos, counts[keep_w], starts[keep_w], stats


def windows_from_rows(
    rows: np.ndarray, seq_len: int = 20, min_peds: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``window_file`` without the account: ``(pos [P, seq_len, 2], counts [W], starts [W])``;
    the pedestrians of window ``w`` are the rows ``sum(counts[:w]) ...`` in ascending id
    order."""
    return window_file(rows, seq_len, min_peds)[:3]
