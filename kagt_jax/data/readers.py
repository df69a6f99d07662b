"""Reading trajectory files: ``frame ped_id x y`` rows in the formats people have.

Whitespace-, tab- or comma-separated; an optional header line naming the columns in any
order (extra columns ignored); ``#`` comments; UTF-8 with or without a byte-order mark.
``parse_trajectory_text`` returns ``[R, 4]`` float64 rows ``frame, ped_id, x, y``; a bad
line raises ``DataError`` naming the file and the 1-based line.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from kagt_jax.errors import DataError  # raised here; defined without JAX for the CLIs

COLUMN_NAMES = {
    "frame": ("frame", "frame_id", "frameid", "frame_number", "t"),
    "ped": ("ped", "ped_id", "pedid", "pedestrian", "pedestrian_id", "id", "agent", "agent_id",
            "track", "track_id"),
    "x": ("x", "pos_x", "x_pos"),
    "y": ("y", "pos_y", "y_pos"),
}


MAX_POSITION_M = 1e7  # the largest |x| or |y| a position may have (metres; UTM fits)

def _fields(line: str, comma: bool) -> list[str]:
    return [p.strip() for p in line.split(",")] if comma else line.split()


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _header_columns(parts: list[str], name: str, lineno: int) -> list[int]:
    """Indices of (frame, ped, x, y) in a header line; a DataError when one is missing."""
    low = [p.strip().strip('"').lower() for p in parts]
    idx = []
    for col, names in COLUMN_NAMES.items():
        hit = [i for i, p in enumerate(low) if p in names]
        if not hit:
            raise DataError(f"{name}:{lineno}: header {parts!r} has no {col!r} column (accepted "
                            f"names: {', '.join(names)})")
        idx.append(hit[0])
    return idx


def parse_trajectory_text(text: str, name: str) -> np.ndarray:
    """Parse trajectory lines to ``[R, 4]`` float64 columns ``frame, ped_id, x, y``.

    Accepted: whitespace-, tab- or comma-separated fields (the separator is the first data
    line's: commas if it has any); an optional header line naming the columns, in any order,
    extra columns ignored (``frame``/``frame_id``, ``ped``/``ped_id``/``id``/``agent``/
    ``track``, ``x``, ``y``; case-insensitive); without a header, exactly ``frame ped_id x
    y``. Blank lines and lines starting with ``#`` are skipped, rows may come in any order.
    A malformed line raises ``DataError`` with the file name, the 1-based line number and
    the text.
    """
    rows = []
    linenos = []
    comma = None
    cols = None  # column indices of frame, ped, x, y (None: no header, the first four)
    width = 4
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if comma is None:
            comma = "," in s
            parts = _fields(s, comma)
            if not all(_is_number(p) for p in parts):
                cols = _header_columns(parts, name, i)
                width = len(parts)
                continue
        parts = _fields(s, comma)
        if len(parts) != width:
            want = "'frame ped_id x y'" if cols is None else f"the header's {width}"
            raise DataError(f"{name}:{i}: expected {width} fields ({want}), got {len(parts)}: "
                            f"{line!r}")
        rows.append(parts if cols is None else [parts[c] for c in cols])
        linenos.append(i)
    if not rows:
        raise DataError(f"{name}: no data lines")
    try:
        arr = np.array(rows, dtype=np.float64)
    except ValueError:
        for parts, i in zip(rows, linenos, strict=True):
            try:
                [float(p) for p in parts]
            except ValueError:
                raise DataError(f"{name}:{i}: not a number in {' '.join(parts)!r}") from None
        raise
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise DataError(f"{name}:{linenos[i]}: non-finite value in {' '.join(rows[i])!r}")
    # The model computes in float32: a value that overflows it would become inf there.
    big = (np.abs(arr) > np.finfo(np.float32).max).any(axis=1)
    if big.any():
        i = int(np.argmax(big))
        raise DataError(f"{name}:{linenos[i]}: value out of the float32 range (|x| > 3.4e38) "
                        f"in {' '.join(rows[i])!r}")
    # Positions are read in float64 and held relative to each window's origin before they
    # become float32 (``loading.window_origins``), so a map frame or UTM coordinates keep
    # their precision: at 1e7 m float64 resolves 2e-9 m. Beyond that (the largest UTM
    # northing) a value is a unit mistake (millimetres, pixels) or garbage.
    far = (np.abs(arr[:, 2:4]) > MAX_POSITION_M).any(axis=1)
    if far.any():
        i = int(np.argmax(far))
        raise DataError(f"{name}:{linenos[i]}: position beyond {MAX_POSITION_M:g} m in "
                        f"{' '.join(rows[i])!r}: positions are metres (is the unit right?)")
    _warn_off_grid(arr[:, 0], linenos, name)
    # Duplicate (frame, ped) rows make a trajectory ambiguous.
    key = np.lexsort((arr[:, 0], arr[:, 1]))
    srt = arr[key]
    dup = (np.diff(srt[:, 0]) == 0) & (np.diff(srt[:, 1]) == 0)
    if dup.any():
        j = int(key[int(np.argmax(dup)) + 1])
        raise DataError(
            f"{name}:{linenos[j]}: duplicate row for frame {arr[j, 0]:g} pedestrian "
            f"{arr[j, 1]:g}: {' '.join(rows[j])!r}"
        )
    return arr


class DataWarning(UserWarning):
    """Something in a data file that is kept as the reference would keep it, but is odd."""


def _warn_off_grid(frames: np.ndarray, linenos: list[int], name: str) -> None:
    """Warn (naming the line) about a frame id off the file's grid: the most common step
    between consecutive frame ids, counted from the first. Such a frame is kept as a frame
    of its own, as the reference does, which shifts the windows around it."""
    u = np.unique(frames)
    if len(u) < 3:
        return
    d = np.diff(u)
    vals, counts = np.unique(d, return_counts=True)
    step = float(vals[np.argmax(counts)])
    k = (frames - u[0]) / step
    off = np.abs(k - np.round(k)) > 1e-6
    if off.any():
        i = int(np.argmax(off))
        warnings.warn(f"{name}:{linenos[i]}: frame {frames[i]:g} is off the file's grid (step "
                      f"{step:g} from frame {u[0]:g}; {int(off.sum())} row(s) off it); it is "
                      "kept as a frame of its own, as the reference does", DataWarning,
                      stacklevel=3)


def read_trajectory_file(path: str | os.PathLike) -> np.ndarray:
    """Read and parse one file (UTF-8, with or without a byte-order mark)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise DataError(f"{path}: cannot read ({e.strerror})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = raw.count(b"\n", 0, e.start) + 1
        raise DataError(f"{path}:{line}: not UTF-8 text (byte 0x{raw[e.start]:02x}); save the "
                        "file as UTF-8 or plain ASCII") from None
    return parse_trajectory_text(text, str(path))

