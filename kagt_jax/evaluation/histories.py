"""Observed histories as a robot has them: any length, NaN where a pedestrian was not seen
(``Predictor.predict``; issue 54). Pure numpy.

``prepare(observed [N, T, 2], obs_len)`` keeps the last ``obs_len`` steps (a shorter history
is NaN in front), gives each pedestrian a status and fills what the model needs:

- ``ok``: all ``obs_len`` positions seen;
- ``padded``: seen at the last step and at least the one before, unseen before that (a
  newcomer): the missing steps are filled backwards (``PADDINGS``, default ``"cv"``: at the
  velocity of its first two seen positions; docs/decisions.md, "Short histories");
- ``too_short``: fewer than 2 positions; ``not_seen``: not seen at the last step (a lost
  track); ``gap``: unseen in the middle of its history.

Only ``ok`` and ``padded`` pedestrians are forecast (and are in the others' graph); the rest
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


__all__ = ["FORECAST", "PADDINGS", "STATUSES", "prepare"]
