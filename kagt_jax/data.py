"""ETH/UCY: reading ``frame ped_id x y`` files, 20-frame windows, a cache, padded batches.

Shapes (B windows, T = 20 frames = 8 observed + 12 predicted, N padded pedestrians):

* ``Split.pos``  ``[W, T, N_max, 2]`` absolute positions (metres, rounded to 4 decimals)
* ``Split.rel``  ``[W, T, N_max, 2]`` displacements ``pos[t] - pos[t-1]``, ``rel[:, 0] = 0``
* ``Split.mask`` ``[W, N_max]`` 1.0 for a real pedestrian, 0.0 for padding
* ``Batch``      the same fields for ``B`` windows padded to one bucket size ``N_b``,
  plus ``wmask [B]`` (1.0 for a real window, 0.0 for a window that only fills the batch).

Pedestrians of a window are ordered by ascending id and left-aligned: real ones first, so
slicing ``[..., :N_b, :]`` of a split padded to ``N_max`` gives the ``N_b``-padded window.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .config import REPO_ROOT, SCENES, DataConfig

CACHE_VERSION = 2  # 2: entries carry the files' DataWarnings ("notes")
SPLITS = ("train", "val", "test")


class DataError(ValueError):
    """Bad or missing trajectory data; the message names the file, line or split."""


# ----------------------------------------------------------------------------- locating data


def resolve_data_root(data_root: str | os.PathLike | None = None) -> Path:
    """``data_root`` if given, else ``$KAGT_DATA_ROOT``, else ``<repo>/../shared/datasets/eth_ucy``.

    Raises ``DataError`` listing every place it looked and how to set the root.
    """
    looked = []
    candidates = []
    if data_root is not None:
        candidates.append(("--data-root", Path(data_root)))
    elif os.environ.get("KAGT_DATA_ROOT"):
        candidates.append(("$KAGT_DATA_ROOT", Path(os.environ["KAGT_DATA_ROOT"])))
    else:
        candidates.append(("default", REPO_ROOT.parent / "shared" / "datasets" / "eth_ucy"))
    for how, path in candidates:
        if path.is_dir() and any((path / s).is_dir() for s in SCENES):
            return path
        looked.append(f"  {path} ({how})")
    raise DataError(
        "ETH/UCY data root not found. Looked in:\n"
        + "\n".join(looked)
        + "\nIt must hold <scene>/{train,val,test}/*.txt for scenes "
        + ", ".join(SCENES)
        + ". Set it with --data-root DIR or the environment variable KAGT_DATA_ROOT=DIR."
    )


def split_files(root: Path, scene: str, split: str) -> list[Path]:
    if scene not in SCENES:
        raise DataError(f"unknown scene {scene!r}; expected one of {SCENES}")
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; expected one of {SPLITS}")
    d = Path(root) / scene / split
    files = sorted(p for p in d.glob("*.txt") if p.is_file()) if d.is_dir() else []
    if not files:
        raise DataError(f"split {scene}/{split}: no *.txt files in {d}")
    return files


# ----------------------------------------------------------------------------- reading


COLUMN_NAMES = {
    "frame": ("frame", "frame_id", "frameid", "frame_number", "t"),
    "ped": ("ped", "ped_id", "pedid", "pedestrian", "pedestrian_id", "id", "agent", "agent_id",
            "track", "track_id"),
    "x": ("x", "pos_x", "x_pos"),
    "y": ("y", "pos_y", "y_pos"),
}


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


# ----------------------------------------------------------------------------- windowing


def windows_from_rows(
    rows: np.ndarray, seq_len: int = 20, min_peds: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Slide a ``seq_len``-frame window (stride 1 over the sorted unique frame ids) over one file.

    A pedestrian belongs to a window only if present in all of its frames; a window is kept
    if it has at least ``min_peds`` of them. Returns ``(pos [P, seq_len, 2] float64 rounded to
    4 decimals, counts [W], starts [W])``: the pedestrians of window ``w`` are the rows
    ``sum(counts[:w]) ...`` in ascending id order; ``starts`` is the window's first frame index.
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
    run_start = np.flatnonzero(brk)
    run_len = np.diff(np.append(run_start, len(ped)))
    ok = run_len >= seq_len
    run_start, run_len = run_start[ok], run_len[ok]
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
    return pos, counts[keep_w], starts[keep_w]


@dataclass
class Split:
    """All windows of one scene/split, padded to ``N_max`` pedestrians (see module docstring)."""

    name: str
    pos: np.ndarray  # [W, T, N_max, 2] float32
    rel: np.ndarray  # [W, T, N_max, 2] float32
    mask: np.ndarray  # [W, N_max] float32
    n: np.ndarray  # [W] int32 pedestrians per window
    file_index: np.ndarray  # [W] which file of the split
    start_frame: np.ndarray  # [W] first frame index inside its file
    files: tuple[str, ...]

    @property
    def num_windows(self) -> int:
        return int(self.n.shape[0])

    @property
    def num_peds(self) -> int:
        return int(self.n.sum())

    @property
    def max_n(self) -> int:
        return int(self.n.max())

    def subset(self, idx: np.ndarray) -> Split:
        idx = np.asarray(idx)
        nmax = int(self.n[idx].max())
        return Split(
            self.name,
            self.pos[idx, :, :nmax],
            self.rel[idx, :, :nmax],
            self.mask[idx, :nmax],
            self.n[idx],
            self.file_index[idx],
            self.start_frame[idx],
            self.files,
        )


def _dense(flat: np.ndarray, counts: np.ndarray, n_max: int) -> np.ndarray:
    """``[P, T, 2]`` pedestrian-windows -> ``[W, T, n_max, 2]`` left-aligned, zero padded."""
    W = len(counts)
    out = np.zeros((W, flat.shape[1], n_max, 2), dtype=np.float32)
    w = np.repeat(np.arange(W), counts)
    j = np.arange(len(w)) - np.repeat(np.cumsum(counts) - counts, counts)
    out[w, :, j] = flat
    return out


def _cache_dir(cfg: DataConfig) -> Path:
    if cfg.cache_dir:
        return Path(cfg.cache_dir)
    if os.environ.get("KAGT_CACHE_DIR"):
        return Path(os.environ["KAGT_CACHE_DIR"])
    return Path.home() / ".cache" / "kagt-jax"


def _process(files: list[Path], seq_len: int, min_peds: int):
    pos_l, cnt_l, fi_l, st_l = [], [], [], []
    for k, f in enumerate(files):
        pos, counts, starts = windows_from_rows(read_trajectory_file(f), seq_len, min_peds)
        pos_l.append(pos)
        cnt_l.append(counts)
        fi_l.append(np.full(len(counts), k, dtype=np.int32))
        st_l.append(starts.astype(np.int32))
    pos = np.concatenate(pos_l)  # float64, rounded
    rel = np.zeros_like(pos)
    rel[:, 1:] = pos[:, 1:] - pos[:, :-1]
    return (
        pos.astype(np.float32),
        rel.astype(np.float32),
        np.concatenate(cnt_l).astype(np.int32),
        np.concatenate(fi_l),
        np.concatenate(st_l),
    )


def _consistent(arrays, seq_len: int) -> bool:
    """A cache entry whose arrays fit together (else it is rebuilt)."""
    pos, rel, counts, file_index, starts = arrays
    return bool(pos.ndim == 3 and pos.shape[1:] == (seq_len, 2) and rel.shape == pos.shape
                and counts.ndim == 1 and len(file_index) == len(counts) == len(starts)
                and int(counts.sum()) == len(pos) and (counts >= 1).all()
                and np.isfinite(pos).all() and np.isfinite(rel).all())


def load_split(
    scene: str,
    split: str,
    cfg: DataConfig | None = None,
    data_root: str | os.PathLike | None = None,
    use_cache: bool = True,
) -> Split:
    """Windows of ``<root>/<scene>/<split>/*.txt`` (files in name order).

    Processed windows are cached under ``cfg.cache_dir`` (else ``$KAGT_CACHE_DIR``, else
    ``~/.cache/kagt-jax``), keyed by the files' content and the windowing parameters.
    """
    cfg = cfg or DataConfig()
    root = resolve_data_root(data_root if data_root is not None else cfg.data_root)
    files = split_files(root, scene, split)
    seq_len = cfg.obs_len + cfg.pred_len
    h = hashlib.sha256()
    h.update(json.dumps([CACHE_VERSION, seq_len, cfg.min_peds]).encode())
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    key = h.hexdigest()[:24]
    cache = _cache_dir(cfg) / f"{scene}-{split}-{key}.npz"
    arrays = None
    notes: list[str] = []  # the files' DataWarnings, kept with the cache entry, shown each time
    if use_cache and cache.is_file():
        try:
            with np.load(cache) as z:
                arrays = tuple(z[k] for k in ("pos", "rel", "counts", "file_index", "starts"))
                notes = [str(x) for x in z["notes"]] if "notes" in z.files else []
            if not _consistent(arrays, seq_len):
                arrays = None
        except Exception:  # a corrupt cache entry is rebuilt, never trusted
            arrays = None
    if arrays is None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DataWarning)
            arrays = _process(files, seq_len, cfg.min_peds)
        notes = []
        for w in caught:
            if not issubclass(w.category, DataWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
                continue
            msg = str(w.message)
            k = next((i for i, f in enumerate(files) if msg.startswith(str(f) + ":")), None)
            notes.append(f"{k}|{msg[len(str(files[k])):]}" if k is not None else f"-|{msg}")
        if use_cache:
            try:
                cache.parent.mkdir(parents=True, exist_ok=True)
                tmp = cache.with_suffix(f".tmp{os.getpid()}.npz")
                np.savez(tmp, **dict(zip(("pos", "rel", "counts", "file_index", "starts"),
                                         arrays, strict=True)), notes=np.array(notes, dtype=str))
                os.replace(tmp, cache)
            except OSError:
                pass  # a read-only cache location only costs speed
    for note in notes:
        k, rest = note.split("|", 1)
        warnings.warn(f"{files[int(k)]}{rest}" if k != "-" else rest, DataWarning, stacklevel=2)
    pos, rel, counts, file_index, starts = arrays
    if len(counts) == 0:
        raise DataError(
            f"split {scene}/{split} has no usable window: no {seq_len}-frame window with at "
            f"least {cfg.min_peds} pedestrians present in every frame (files: "
            + ", ".join(f.name for f in files) + ")"
        )
    n_max = int(counts.max())
    mask = np.zeros((len(counts), n_max), dtype=np.float32)
    mask[np.arange(n_max)[None, :] < counts[:, None]] = 1.0
    return Split(
        name=f"{scene}/{split}",
        pos=_dense(pos, counts, n_max),
        rel=_dense(rel, counts, n_max),
        mask=mask,
        n=counts,
        file_index=file_index,
        start_frame=starts,
        files=tuple(f.name for f in files),
    )


# ----------------------------------------------------------------------------- batches


class Batch(NamedTuple):
    """``B`` windows padded to ``N`` pedestrians (a JAX pytree)."""

    pos: np.ndarray  # [B, T, N, 2]
    rel: np.ndarray  # [B, T, N, 2]
    mask: np.ndarray  # [B, N]  (already multiplied by wmask)
    wmask: np.ndarray  # [B]


def bucket_size(n: int, buckets: tuple[int, ...]) -> int:
    """Smallest bucket >= n (n itself when it exceeds every bucket)."""
    for b in buckets:
        if n <= b:
            return b
    return int(n)


def bucket_sizes(n: np.ndarray, buckets: tuple[int, ...]) -> np.ndarray:
    """``bucket_size`` for every entry of ``n`` at once."""
    n = np.asarray(n)
    b = np.asarray(buckets)
    i = np.searchsorted(b, n)
    return np.where(i < len(b), b[np.minimum(i, len(b) - 1)], n)


def make_batch(split: Split, idx: np.ndarray, n_pad: int) -> Batch:
    """Gather windows ``idx`` (``-1`` = an empty filler window) padded to ``n_pad`` pedestrians."""
    idx = np.asarray(idx)
    valid = idx >= 0
    safe = np.where(valid, idx, 0)
    need = int(split.n[safe[valid]].max()) if valid.any() else 1
    if n_pad < need:
        raise ValueError(f"n_pad={n_pad} is smaller than the largest window ({need})")

    def fit(a, axis):
        a = a[safe]
        width = a.shape[axis]
        if width >= n_pad:
            return np.take(a, np.arange(n_pad), axis=axis)
        pad = [(0, 0)] * a.ndim
        pad[axis] = (0, n_pad - width)
        return np.pad(a, pad)

    wm = valid.astype(np.float32)
    return Batch(
        pos=fit(split.pos, 2) * wm[:, None, None, None],
        rel=fit(split.rel, 2) * wm[:, None, None, None],
        mask=fit(split.mask, 1) * wm[:, None],
        wmask=wm,
    )


def eval_plan(split: Split, buckets: tuple[int, ...], nodes_per_batch: int = 2048,
              cap: bool = True):
    """Batches for evaluation: windows grouped by bucket, a fixed batch size per bucket.

    Returns a list of ``(idx [B_b], n_pad)``; ``idx`` is padded with ``-1``. Every window
    appears exactly once. Shapes: one per bucket used. ``cap``: a bucket with few windows
    gets a smaller batch (the next power of two), which saves filler work but makes the
    shapes depend on the split; ``cap=False`` keeps ``nodes_per_batch // b`` everywhere, so
    every split shares the same few compiled shapes.
    """
    plan = []
    sizes = bucket_sizes(split.n, buckets)
    for b in sorted(set(sizes.tolist())):
        members = np.flatnonzero(sizes == b)
        bs = max(1, nodes_per_batch // b)
        if cap:  # no giant filler
            bs = min(bs, 1 << int(np.ceil(np.log2(max(len(members), 1)))))
        for i in range(0, len(members), bs):
            chunk = members[i : i + bs]
            plan.append((np.pad(chunk, (0, bs - len(chunk)), constant_values=-1), int(b)))
    return plan


class IIDStep(NamedTuple):
    """One update of ``batching = "iid"``: the reference's random batch, cut into micro-batches.

    ``chunks``: ``(idx [c], n_pad, ema_w [c])`` per micro-batch (``-1`` = filler, weight 0;
    ``c`` depends only on ``n_pad``); ``ema_w[i] = m (1 - m)^later_i`` with ``later_i``
    the number of the batch's windows after window ``i`` in the batch's random order, so the
    running statistics come out as if the windows had been seen one at a time in that order;
    ``keep = (1 - m)^n_real``.
    """

    chunks: list
    keep: float
    n_real: int


def iid_plan(split: Split, batch_size: int, buckets: tuple[int, ...], seed: int, epoch: int,
             micro_nodes: int, momentum: float = 0.1) -> list[IIDStep]:
    """One epoch of the reference's batches at bucketed cost (``batching = "iid"``).

    The windows of the epoch are the same random permutation as ``mode="mixed"`` cut into
    batches of ``batch_size`` (an i.i.d. draw of windows of every size, as the reference
    trains). Each batch is sorted by pedestrian count and packed greedily into micro-batches
    of at most ``micro_nodes`` padded pedestrian slots: a micro-batch padded to bucket ``b``
    holds ``max(1, micro_nodes // b)`` windows (fillers make up the rest), so its shape is one
    of one per bucket and a batch of mostly small windows no longer pays for its largest.
    """
    rng = np.random.default_rng([seed, epoch])
    perm = rng.permutation(split.num_windows)
    sizes = bucket_sizes(split.n, buckets)
    cap = lambda b: max(1, min(batch_size, micro_nodes // int(b)))
    steps = []
    for i in range(0, len(perm), batch_size):
        batch = perm[i : i + batch_size]
        n = len(batch)
        later = n - 1 - np.arange(n)
        w = momentum * (1.0 - momentum) ** later
        order = np.argsort(split.n[batch], kind="stable")
        bs = sizes[batch[order]]
        chunks = []
        a = 0
        while a < n:
            j = a
            while j + 1 < n and j + 2 - a <= cap(bs[j + 1]):
                j += 1
            sel = order[a : j + 1]
            c = cap(bs[j])
            idx = np.pad(batch[sel], (0, c - len(sel)), constant_values=-1)
            ew = np.pad(w[sel], (0, c - len(sel))).astype(np.float32)
            chunks.append((idx, int(bs[j]), ew))
            a = j + 1
        steps.append(IIDStep(chunks, float((1.0 - momentum) ** n), n))
    return steps


def train_plan(
    split: Split,
    batch_size: int,
    buckets: tuple[int, ...],
    seed: int,
    epoch: int,
    mode: str = "bucketed",
):
    """One epoch of training batches: a list of ``(idx [B], n_pad)``.

    Deterministic in ``(seed, epoch)``. ``mixed``: a random permutation cut into batches of
    ``batch_size`` (the reference's composition), each padded to the bucket of its largest
    window; the last batch is filled with ``-1`` (empty windows that carry no loss).
    ``bucketed``: the permutation is split by bucket and cut into full batches inside each
    bucket; a bucket's leftover windows (fewer than ``batch_size``) join the next larger
    bucket, so only the top bucket leaves a remainder, which forms one last batch of
    ``W mod batch_size`` windows (a constant, so one extra shape). The batches' order is
    then shuffled. Every window appears exactly once per epoch.
    """
    rng = np.random.default_rng([seed, epoch])
    perm = rng.permutation(split.num_windows)
    sizes = bucket_sizes(split.n, buckets)
    plan = []
    if mode == "mixed":
        for i in range(0, len(perm), batch_size):
            chunk = perm[i : i + batch_size]
            n_pad = int(sizes[chunk].max())
            plan.append((np.pad(chunk, (0, batch_size - len(chunk)), constant_values=-1), n_pad))
        return plan
    if mode != "bucketed":
        raise ValueError(f"unknown batching mode {mode!r}")
    carry = np.zeros(0, dtype=perm.dtype)
    levels = sorted(set(sizes.tolist()))
    for b in levels:
        g = np.concatenate([carry, perm[sizes[perm] == b]])
        full = len(g) // batch_size * batch_size
        for i in range(0, full, batch_size):
            plan.append((g[i : i + batch_size], int(b)))
        carry = g[full:]
    if len(carry):
        plan.append((carry, int(levels[-1])))
    order = rng.permutation(len(plan))
    return [plan[i] for i in order]
