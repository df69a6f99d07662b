"""Observed histories as a robot has them: any length, NaN where a pedestrian was not seen
(``Predictor.predict``). Pure numpy.

``prepare(observed [N, T, 2], obs_len)`` keeps the last ``obs_len`` steps (a shorter history
is NaN in front), gives each pedestrian a status and fills what the model needs:

- ``ok``: all ``obs_len`` positions seen;
- ``padded``: seen at the last step and at least the one before, unseen before that (a
  newcomer): the missing steps are filled backwards (``PADDINGS``, default ``"cv"``: at the
  velocity of its first two seen positions; docs/decisions.md, "Short histories");
- ``too_short``: fewer than 2 positions; ``not_seen``: not seen at the last step (a lost
  track); ``gap``: unseen in the middle of its history.

``resample(observed, dt)`` first turns a history sampled every ``dt`` seconds into the
models' 0.4 s steps (``Predictor.predict(..., dt=0.1)`` for 10 Hz). Only ``ok`` and ``padded``
pedestrians are forecast (and are in the others' graph); the rest
get NaN outputs. ``STATUSES`` lists the names in that order.
"""

from __future__ import annotations

import numpy as np

from kagt_jax.errors import UserError

STATUSES = ("ok", "padded", "too_short", "not_seen", "gap")
FORECAST = ("ok", "padded")


def _pad_cv(obs: np.ndarray, first: int) -> np.ndarray:
    """Fill ``obs [T, 2]`` before index ``first`` at the velocity of the first two seen."""
    v = obs[first + 1] - obs[first]
    back = np.arange(first, 0, -1)[:, None]  # steps back from the first seen position
    out = obs.copy()
    out[:first] = obs[first] - back * v
    return out


def _pad_repeat(obs: np.ndarray, first: int) -> np.ndarray:
    """Fill ``obs [T, 2]`` before index ``first`` with the first seen position (standing)."""
    out = obs.copy()
    out[:first] = obs[first]
    return out


PADDINGS = {"cv": _pad_cv, "repeat": _pad_repeat}


def resample(observed, dt: float, step: float = 0.4) -> np.ndarray:
    """``observed [N, T, 2]`` sampled every ``dt`` seconds (the last at time 0) -> the same
    tracks every ``step`` seconds, as many steps as the history spans (linear interpolation
    between each pedestrian's seen positions; NaN outside them, so a track seen for less than
    ``step`` is a newcomer of ``prepare``). ``dt == step`` returns the input."""
    obs = np.asarray(observed, np.float64)
    if not dt > 0:
        raise UserError(f"dt must be > 0 seconds (got {dt})")
    if obs.ndim != 3 or obs.shape[2] != 2:
        raise UserError(f"observed must be [N, T, 2] (got {obs.shape})")
    if abs(dt - step) < 1e-9:
        return obs
    N, T, _ = obs.shape
    t_in = (np.arange(T) - (T - 1)) * dt
    n_out = int(np.floor((T - 1) * dt / step + 1e-9)) + 1
    t_out = (np.arange(n_out) - (n_out - 1)) * step
    out = np.full((N, n_out, 2), np.nan)
    for i in range(N):
        seen = ~np.isnan(obs[i]).any(-1)
        if not seen.any():
            continue
        ts = t_in[seen]
        inside = (t_out >= ts[0] - 1e-9) & (t_out <= ts[-1] + 1e-9)
        for c in range(2):
            out[i, inside, c] = np.interp(t_out[inside], ts, obs[i, seen, c])
    return out


def prepare(observed, obs_len: int, pad: str = "cv"):
    """``observed [N, T, 2]`` (float, NaN = not seen) -> ``(filled [N, obs_len, 2] float64,
    forecast [N] bool, status [N] str)``; ``filled`` is 0 where ``forecast`` is False. A
    ``UserError`` for another shape, an infinite value or an unknown ``pad``."""
    obs = np.asarray(observed, np.float64)
    if obs.ndim != 3 or obs.shape[2] != 2 or obs.shape[1] < 1:
        raise UserError(f"observed must be [N, T, 2] (T >= 1 steps, the last {obs_len} used; "
                        f"got {obs.shape})")
    if np.isinf(obs).any():
        raise UserError("observed holds infinite values (NaN marks a position not seen)")
    if pad not in PADDINGS:
        raise UserError(f"unknown pad {pad!r}; expected one of {', '.join(PADDINGS)}")
    N, T, _ = obs.shape
    if T >= obs_len:
        obs = obs[:, T - obs_len:]
    else:
        obs = np.concatenate([np.full((N, obs_len - T, 2), np.nan), obs], axis=1)
    seen = ~np.isnan(obs).any(-1)  # [N, L]
    filled = np.zeros_like(obs)
    status = np.empty(N, dtype=object)
    for i in range(N):
        s = seen[i]
        idx = np.flatnonzero(s)
        if s.all():
            status[i], filled[i] = "ok", obs[i]
        elif not s[-1]:
            status[i] = "not_seen"
        elif len(idx) < 2:
            status[i] = "too_short"
        elif not s[idx[0]:].all():
            status[i] = "gap"
        else:
            status[i], filled[i] = "padded", PADDINGS[pad](obs[i], int(idx[0]))
    forecast = np.isin(status, FORECAST)
    return filled, forecast, status.astype(str)


def radius_groups(last: np.ndarray, radius: float) -> np.ndarray:
    """``last [n, 2]`` positions -> ``[n]`` group labels ``0, 1, ...`` (numbered in order of
    first appearance): the connected components of "within ``radius`` m of each other", so
    two pedestrians share a graph when a chain of neighbours closer than ``radius`` links
    them (``Predictor.predict(radius=...)``)."""
    n = len(last)
    d2 = np.sum(np.square(last[:, None] - last[None]), -1)
    near = d2 <= radius * radius
    lab = np.full(n, -1)
    g = 0
    for i in range(n):
        if lab[i] >= 0:
            continue
        todo, lab[i] = [i], g
        while todo:
            j = todo.pop()
            for k in np.flatnonzero(near[j] & (lab < 0)):
                lab[k] = g
                todo.append(k)
        g += 1
    return lab


__all__ = ["FORECAST", "PADDINGS", "STATUSES", "prepare", "radius_groups", "resample"]
