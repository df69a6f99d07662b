"""Loading splits: read and window the files, through a cache keyed by their content.

``load_split(scene, split)`` for a scene under a data root, ``load_files(files, name)`` for
loose files; both return a ``kagt_jax.data.split.Split`` with its data report.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kagt_jax.config import DataConfig
from kagt_jax.data.convert import conversion_key
from kagt_jax.data.files import file_windows
from kagt_jax.data.layout import resolve_data_root, split_files
from kagt_jax.data.readers import DataError, DataWarning
from kagt_jax.data.report import format_report, split_report
from kagt_jax.data.split import Split
from kagt_jax.data.windows import STATS_KEYS
from kagt_jax.runtime import data_cache_dir

# 5: TrajNet++ scenes that give no window, counted in the report; 6: positions
# relative to a per-window origin (``window_origins``)
CACHE_VERSION = 6  # 2: the files' DataWarnings ("notes"); 3: the data report; 4: a digest


def _dense(flat: np.ndarray, counts: np.ndarray, n_max: int) -> np.ndarray:
    """``[P, T, 2]`` pedestrian-windows -> ``[W, T, n_max, 2]`` left-aligned, zero padded."""
    W = len(counts)
    out = np.zeros((W, flat.shape[1], n_max, 2), dtype=np.float32)
    w = np.repeat(np.arange(W), counts)
    j = np.arange(len(w)) - np.repeat(np.cumsum(counts) - counts, counts)
    out[w, :, j] = flat
    return out


def displacements(pos: np.ndarray) -> np.ndarray:
    """``pos [..., T, 2]`` float64 positions on the 0.1 mm grid (``data.windows`` rounds them)
    -> ``[..., T - 1, 2]`` steps ``pos[t] - pos[t-1]``, put back on that grid.

    A float64 difference carries the two positions' representation error (1e-15 m near the
    origin, 1e-9 m at 5e6 m), so two walkers with the same step would get steps that differ in
    float32's last bit far from the origin, and Social-STGCNN's kernel ``1/||rel_i - rel_j||``
    jumps from 0 (equal steps) to 1e7 there. On the grid, equal steps are equal numbers."""
    return np.round(pos[..., 1:, :] - pos[..., :-1, :], 4)


def window_origins(pos: np.ndarray, counts: np.ndarray, obs_len: int) -> np.ndarray:
    """``origin [W, 2]`` float64: the mean of each window's last observed positions, from
    the pedestrian-windows ``pos [P, T, 2]`` (float64, as read) grouped by ``counts [W]``.

    Positions are kept relative to it (``Split.pos = world - origin``) and only then made
    float32, so no number depends on where the file puts its origin: float32 keeps 1e-6 m
    within 10 m of the origin but 1 mm at 1e4 m, and a difference of two far-out positions
    (a distance, a centred TCC) would inherit that (docs/decisions.md, "Coordinates")."""
    starts = np.cumsum(counts) - counts
    return np.add.reduceat(pos[:, obs_len - 1], starts, axis=0) / counts[:, None]


def _cache_dir(cfg: DataConfig) -> Path:
    return Path(cfg.cache_dir) if cfg.cache_dir else data_cache_dir()


def _process(files: list[Path], cfg: DataConfig):
    """Read, convert and window ``files`` (``files.file_windows``): the five arrays of a cache
    entry and each file's stats."""
    pos_l, cnt_l, fi_l, st_l, stats = [], [], [], [], []
    for k, f in enumerate(files):
        pos, counts, starts, st = file_windows(f, cfg)
        pos_l.append(pos)
        cnt_l.append(counts)
        fi_l.append(np.full(len(counts), k, dtype=np.int32))
        st_l.append(starts.astype(np.int32))
        stats.append(st)
    pos = np.concatenate(pos_l)  # float64, rounded
    rel = np.zeros_like(pos)
    rel[:, 1:] = displacements(pos)
    counts = np.concatenate(cnt_l).astype(np.int32)
    origin = (window_origins(pos, counts, cfg.obs_len) if len(counts)
              else np.zeros((0, 2)))
    arrays = (
        (pos - np.repeat(origin, counts, axis=0)[:, None]).astype(np.float32),
        rel.astype(np.float32),
        counts,
        np.concatenate(fi_l),
        np.concatenate(st_l),
        origin,
    )
    return arrays, stats


def _consistent(arrays, seq_len: int) -> bool:
    """A cache entry whose arrays fit together (else it is rebuilt)."""
    pos, rel, counts, file_index, starts, origin = arrays
    return bool(pos.ndim == 3 and pos.shape[1:] == (seq_len, 2) and rel.shape == pos.shape
                and counts.ndim == 1 and len(file_index) == len(counts) == len(starts)
                and origin.shape == (len(counts), 2) and origin.dtype == np.float64
                and int(counts.sum()) == len(pos) and (counts >= 1).all()
                and np.isfinite(pos).all() and np.isfinite(rel).all()
                and np.isfinite(origin).all())


ENTRY_KEYS = ("pos", "rel", "counts", "file_index", "starts", "origin")


def _entry_digest(arrays, notes, stats) -> str:
    """sha256 over a cache entry's arrays (dtype, shape, bytes), notes and stats."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(json.dumps([list(notes), stats]).encode())
    return h.hexdigest()


def _stats_ok(stats, n_files: int) -> bool:
    return (isinstance(stats, list) and len(stats) == n_files
            and all(isinstance(s, dict) and set(STATS_KEYS) <= set(s) for s in stats))


def load_split(
    scene: str,
    split: str,
    cfg: DataConfig | None = None,
    data_root: str | os.PathLike | None = None,
    use_cache: bool = True,
) -> Split:
    """Windows of ``<root>/<scene>/<split>/`` (files in name order), named ``scene/split``."""
    cfg = cfg or DataConfig()
    root = resolve_data_root(data_root if data_root is not None else cfg.data_root)
    return load_files(split_files(root, scene, split), f"{scene}/{split}", cfg, use_cache)


def load_files(files: Sequence[str | os.PathLike], name: str, cfg: DataConfig | None = None,
               use_cache: bool = True) -> Split:
    """Windows of ``files`` (in the order given) as one split called ``name``.

    Processed windows are cached under ``cfg.cache_dir`` (else ``$KAGT_CACHE_DIR``, else
    ``~/.cache/kagt-jax``), keyed by the files' names and content and the windowing
    parameters; the entry keeps the files' ``DataWarning``s (shown again on every load) and
    the data report (``Split.report``).
    """
    cfg = cfg or DataConfig()
    files = [Path(f) for f in files]
    seq_len = cfg.obs_len + cfg.pred_len
    h = hashlib.sha256()
    h.update(json.dumps([CACHE_VERSION, seq_len, cfg.min_peds]).encode())
    h.update(conversion_key(cfg).encode())  # nothing for metric data at the file's rate
    for f in files:
        h.update(f.name.encode())
        try:
            h.update(f.read_bytes())
        except OSError as e:
            raise DataError(f"{f}: cannot read ({e.strerror})") from None
    key = h.hexdigest()[:24]
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-") or "files"
    cache = _cache_dir(cfg) / f"{safe}-{key}.npz"
    arrays = stats = None
    notes: list[str] = []  # the files' DataWarnings, kept with the cache entry, shown each time
    if use_cache and cache.is_file():
        try:
            with np.load(cache) as z:
                arrays = tuple(z[k] for k in ENTRY_KEYS)
                notes = [str(x) for x in z["notes"]] if "notes" in z.files else []
                stats = json.loads(str(z["stats"])) if "stats" in z.files else None
                digest = str(z["digest"]) if "digest" in z.files else None
            if not _consistent(arrays, seq_len) or not _stats_ok(stats, len(files)):
                arrays = None
            elif digest != _entry_digest(arrays, notes, stats):
                warnings.warn(f"data cache entry {cache} does not match its digest (changed "
                              "after it was written); rebuilding it from the files",
                              RuntimeWarning, stacklevel=2)
                arrays = None
        except Exception:  # a corrupt cache entry is rebuilt, never trusted
            arrays = None
    if arrays is None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DataWarning)
            arrays, stats = _process(files, cfg)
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
                np.savez(tmp, **dict(zip(ENTRY_KEYS, arrays, strict=True)),
                         notes=np.array(notes, dtype=str), stats=np.array(json.dumps(stats)),
                         digest=np.array(_entry_digest(arrays, notes, stats)))
                os.replace(tmp, cache)
            except OSError:
                pass  # a read-only cache location only costs speed
    for note in notes:
        k, rest = note.split("|", 1)
        warnings.warn(f"{files[int(k)]}{rest}" if k != "-" else rest, DataWarning, stacklevel=2)
    pos, rel, counts, file_index, starts, origin = arrays
    report = split_report(name, [str(f) for f in files], stats, cfg)
    if len(counts) == 0:
        raise DataError(
            f"split {name} has no usable window: no {seq_len}-frame window with at "
            f"least {cfg.min_peds} pedestrians present in every frame (files: "
            + ", ".join(f.name for f in files) + ")\n" + report_text(report)
        )
    n_max = int(counts.max())
    mask = np.zeros((len(counts), n_max), dtype=np.float32)
    mask[np.arange(n_max)[None, :] < counts[:, None]] = 1.0
    return Split(
        name=name,
        pos=_dense(pos, counts, n_max),
        rel=_dense(rel, counts, n_max),
        mask=mask,
        n=counts,
        file_index=file_index,
        start_frame=starts,
        files=tuple(f.name for f in files),
        report=report,
        origin=origin,
    )


def report_text(report: dict) -> str:
    return format_report(report)
