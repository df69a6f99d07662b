"""One moment of a trajectory file as ``Predictor.predict`` takes it.

``scene_moment(rows, frame)`` cuts the rows ``[R, 4]`` (frame, pedestrian, x, y) of a file at
the frame id ``frame``: the pedestrians seen in the ``obs_len`` frame ids ending there, each
with its observed positions ``[obs_len, 2]`` (NaN at a frame it was not seen: the Predictor
pads a newcomer and reports a lost or broken track, ``kagt_jax.evaluation.histories``), its
ground truth where the file has it, and a status. Nothing is dropped without a word: a
pedestrian seen at fewer than ``min_seen`` of the frames, or with two rows at one frame, is
listed in ``dropped`` with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kagt_jax.errors import UserError


@dataclass
class SceneMoment:
    """The pedestrians of one file seen in the ``obs_len`` frame ids ending at ``frame``.

    ``ids [N]`` pedestrian ids, ``observed [N, obs_len, 2]`` (NaN where not seen),
    ``obs_frames [obs_len]``, ``future_frames`` (up to ``pred_len`` frame ids after
    ``frame``), ``ground_truth [N, pred_len, 2]`` with NaN rows for pedestrians not present
    once in every future frame (all NaN when the file ends before ``pred_len`` more frames),
    ``seen [N]`` how many of the observed frames each was seen at, ``dropped`` ``{id:
    reason}`` of the pedestrians of those frames left out.
    """

    ids: np.ndarray
    observed: np.ndarray
    obs_frames: np.ndarray
    future_frames: np.ndarray
    ground_truth: np.ndarray
    seen: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    dropped: dict = field(default_factory=dict)


def scene_moment(rows: np.ndarray, frame: float, obs_len: int = 8, pred_len: int = 12,
                 name: str = "<rows>", min_seen: int | None = None) -> SceneMoment:
    """Cut ``rows [R, 4]`` (frame, ped, x, y) at ``frame`` (a ``UserError`` says why not).
    ``min_seen``: the fewest observed frames a pedestrian is kept with (default
    ``obs_len``: complete histories only; 2 keeps newcomers, which ``Predictor.predict``
    pads backwards; fewer positions are dropped with a reason)."""
    min_seen = obs_len if min_seen is None else int(min_seen)
    if not 1 <= min_seen <= obs_len:
        raise UserError(f"min_seen must be in 1..{obs_len} (got {min_seen})")
    frames = np.unique(rows[:, 0])
    i = int(np.searchsorted(frames, frame))
    if i >= len(frames) or frames[i] != frame:
        near = frames[max(0, i - 2): i + 2]
        raise UserError(f"{name}: frame {frame:g} is not a frame id of the file (they run "
                         f"from {frames[0]:g} to {frames[-1]:g}; nearest: "
                         f"{', '.join(f'{f:g}' for f in near)})")
    if i < obs_len - 1:
        raise UserError(f"{name}: frame {frame:g} is the file's frame number {i + 1}; "
                         f"predicting needs {obs_len} observed frames (the first possible "
                         f"frame is {frames[obs_len - 1]:g})")
    obs_f = frames[i - obs_len + 1: i + 1]
    fut_f = frames[i + 1: i + 1 + pred_len]
    sel = rows[np.isin(rows[:, 0], obs_f)]
    slot = {f: t for t, f in enumerate(obs_f)}
    keep, observed, seen, dropped = [], [], [], {}
    for p in np.unique(sel[:, 1]):
        r = sel[sel[:, 1] == p]
        fr, cnt = np.unique(r[:, 0], return_counts=True)
        if (cnt > 1).any():
            dropped[float(p)] = f"{int(cnt.max())} rows at frame {fr[cnt > 1][0]:g}"
            continue
        if len(fr) < min_seen:
            dropped[float(p)] = f"seen at {len(fr)} of the {obs_len} observed frames"
            continue
        o = np.full((obs_len, 2), np.nan)
        for f, x, y in r[:, [0, 2, 3]]:
            o[slot[f]] = (x, y)
        keep.append(p)
        observed.append(o)
        seen.append(len(fr))
    if not keep:
        raise UserError(f"{name}: no pedestrian is present in at least {min_seen} of the "
                         f"{obs_len} frames {obs_f[0]:g}..{obs_f[-1]:g}"
                         + (f" ({len(dropped)} dropped: {_first(dropped)})" if dropped else ""))
    ids = np.asarray(keep)
    gt = np.full((len(ids), pred_len, 2), np.nan)
    if len(fut_f) == pred_len:
        fut = rows[np.isin(rows[:, 0], fut_f)]
        for j, p in enumerate(ids):
            r = fut[fut[:, 1] == p]
            if len(r) == pred_len and len(np.unique(r[:, 0])) == pred_len:
                gt[j] = r[np.argsort(r[:, 0], kind="stable")][:, 2:4]
    return SceneMoment(ids, np.asarray(observed), obs_f, fut_f, gt, np.asarray(seen), dropped)


def _first(dropped: dict) -> str:
    p, why = next(iter(dropped.items()))
    return f"pedestrian {p:g}: {why}"


__all__ = ["SceneMoment", "scene_moment"]
