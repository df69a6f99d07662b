"""Pixels to metres and other frame rates: applied to a file's rows before windowing.

``load_homography(path) -> [3, 3]``: a 3x3 image-to-world matrix in the ETH ``H.txt``
convention (three rows of three numbers, whitespace- or comma-separated): a pixel
``(x, y)`` maps to the world point ``(X / W, Y / W)`` with ``[X, Y, W] = H @ [x, y, 1]``
(the file's x and y columns are used as they are: data in (row, column) order needs them
swapped). ``scale`` (metres per pixel) is the simpler case, ``X = s * x``.
``resample(rows, k)`` keeps every ``k``-th frame of the file's frame grid (its most common
step between frame ids, counted from the first frame): 25 fps video with ``k = 10`` gives
the 0.4 s steps the models were trained on. ``frame_step_for(fps)`` is that ``k`` for a
frame rate (it must be a whole number).

``convert_rows(rows [R, 4], cfg: DataConfig, name)`` applies ``cfg.homography`` or
``cfg.scale`` and ``cfg.frame_step``; ``describe(cfg)`` says what was done (the data report).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from kagt_jax.data.readers import MAX_POSITION_M, DataError
from kagt_jax.errors import UserError

STEP_S = 0.4  # seconds between the frames the models were trained on (ETH/UCY at 2.5 fps)


def load_homography(path: str | os.PathLike) -> np.ndarray:
    """The 3x3 matrix of an ``H.txt``-style file; a ``DataError`` naming the file otherwise."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"{path}: cannot read the homography ({e})") from None
    rows = [line.replace(",", " ").split() for line in text.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]
    try:
        h = np.array([[float(v) for v in r] for r in rows], np.float64)
    except ValueError:
        raise DataError(f"{path}: a homography is 3 rows of 3 numbers (got {rows!r:.120})") \
            from None
    if h.shape != (3, 3) or not np.isfinite(h).all():
        raise DataError(f"{path}: a homography is 3 rows of 3 finite numbers (got shape "
                        f"{h.shape})")
    if abs(np.linalg.det(h)) < 1e-12:
        raise DataError(f"{path}: the homography is singular (determinant "
                        f"{np.linalg.det(h):.3g})")
    return h


def to_world(xy: np.ndarray, h: np.ndarray | None = None, scale: float | None = None):
    """``[R, 2]`` pixels -> metres with the homography ``h`` or ``scale`` m/px."""
    if h is not None:
        p = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ h.T
        return p[:, :2] / p[:, 2:3]
    if scale is not None:
        return xy * scale
    return xy


def frame_step_for(fps: float) -> int:
    """The ``frame_step`` that turns ``fps`` into 0.4 s steps; a ``ValueError`` unless whole."""
    k = fps * STEP_S
    if fps <= 0 or abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise UserError(f"--fps {fps:g}: 0.4 s is not a whole number of frames at this rate "
                         f"({k:g}); resample the file to a multiple of 2.5 fps first")
    return int(round(k))


def resample(rows: np.ndarray, k: int) -> np.ndarray:
    """The rows on every ``k``-th frame of the file's frame grid (see the module docstring)."""
    if k == 1 or len(rows) == 0:
        return rows
    frames = np.unique(rows[:, 0])
    if len(frames) < 2:
        return rows
    d = np.diff(frames)
    vals, counts = np.unique(d, return_counts=True)
    step = float(vals[np.argmax(counts)])
    idx = (rows[:, 0] - frames[0]) / step
    on = np.abs(idx - np.round(idx)) < 1e-6
    keep = on & (np.round(idx).astype(np.int64) % k == 0)
    return rows[keep]


def convert_rows(rows: np.ndarray, cfg, name: str) -> np.ndarray:
    """``rows`` with ``cfg.homography`` / ``cfg.scale`` and ``cfg.frame_step`` applied."""
    if cfg.homography is None and cfg.scale is None and cfg.frame_step == 1:
        return rows
    out = resample(rows, cfg.frame_step)
    if cfg.homography is not None or cfg.scale is not None:
        h = load_homography(cfg.homography) if cfg.homography is not None else None
        out = out.copy()
        out[:, 2:4] = to_world(out[:, 2:4], h, cfg.scale)
        far = ~np.isfinite(out[:, 2:4]).all(1) | (np.abs(out[:, 2:4]) > MAX_POSITION_M).any(1)
        if far.any():
            i = int(np.argmax(far))
            raise DataError(f"{name}: row {i + 1} maps to {out[i, 2]:g}, {out[i, 3]:g} m, "
                            f"beyond {MAX_POSITION_M:g} m: is the homography for this file?")
    return out


def describe(cfg) -> str | None:
    """One line for the data report, or None when the rows are used as they are."""
    parts = []
    if cfg.homography is not None:
        parts.append(f"pixels -> metres with the homography {cfg.homography}")
    elif cfg.scale is not None:
        parts.append(f"pixels -> metres at {cfg.scale:g} m/px")
    if cfg.frame_step != 1:
        parts.append(f"every {cfg.frame_step}th frame kept")
    return "; ".join(parts) if parts else None


def conversion_key(cfg) -> str:
    """What the cache key needs of the conversion (the homography file's content)."""
    if cfg.homography is None and cfg.scale is None and cfg.frame_step == 1:
        return ""
    h = load_homography(cfg.homography).tobytes().hex() if cfg.homography is not None else ""
    return f"{h}|{cfg.scale!r}|{cfg.frame_step}"

