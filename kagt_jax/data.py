"""Trajectory data: scenes and splits on disk, their 20-frame windows, and a cache.

A *data root* holds scene folders; a *scene* is any folder with split subfolders
(``train/``, ``val/``, ``test/``; a command needs only the ones it reads), each holding
trajectory files (``*.txt``, ``*.csv``, ``*.tsv``; formats: ``kagt_jax.readers``). The
standard root is ETH/UCY's five scenes. Loose files (``load_files``) form a split too.

Shapes (W windows, T = 20 frames = 8 observed + 12 predicted, N_max pedestrians):

* ``Split.pos``  ``[W, T, N_max, 2]`` absolute positions (metres, rounded to 4 decimals)
* ``Split.rel``  ``[W, T, N_max, 2]`` displacements ``pos[t] - pos[t-1]``, ``rel[:, 0] = 0``
* ``Split.mask`` ``[W, N_max]`` 1.0 for a real pedestrian, 0.0 for padding

Pedestrians of a window are ordered by ascending id and left-aligned: real ones first, so
slicing ``[..., :N_b, :]`` of a split padded to ``N_max`` gives the ``N_b``-padded window.
Batches and epoch plans are in ``kagt_jax.batching`` (re-exported here).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .batching import (  # noqa: F401  (re-exported: the data API in one place)
    Batch,
    IIDStep,
    bucket_size,
    bucket_sizes,
    eval_plan,
    iid_plan,
    make_batch,
    train_plan,
)
from .config import REPO_ROOT, SCENES, DataConfig
from .readers import (  # noqa: F401
    COLUMN_NAMES,
    DataError,
    DataWarning,
    parse_trajectory_text,
    read_trajectory_file,
)
from .windows import window_file, windows_from_rows  # noqa: F401

CACHE_VERSION = 3  # 2: entries carry the files' DataWarnings ("notes"); 3: the data report
SPLITS = ("train", "val", "test")
TRAJECTORY_SUFFIXES = (".txt", ".csv", ".tsv")

# ----------------------------------------------------------------------------- locating data


def default_data_root() -> Path:
    return REPO_ROOT.parent / "shared" / "datasets" / "eth_ucy"


def _splits_in(d: Path) -> list[str]:
    return [s for s in SPLITS if (d / s).is_dir()]


def scene_names(root: str | os.PathLike) -> list[str]:
    """The scenes under ``root``: its subfolders that hold at least one split folder; the
    ETH/UCY names first in their standard order, then the others sorted."""
    root = Path(root)
    found = sorted(p.name for p in root.iterdir() if p.is_dir() and _splits_in(p)) \
        if root.is_dir() else []
    return [s for s in SCENES if s in found] + [s for s in found if s not in SCENES]


def _listing(d: Path, limit: int = 8) -> str:
    names = sorted(p.name + ("/" if p.is_dir() else "") for p in d.iterdir())
    if not names:
        return "nothing (it is empty)"
    more = f", ... ({len(names) - limit} more)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def resolve_data_root(data_root: str | os.PathLike | None = None) -> Path:
    """``data_root`` if given, else ``$KAGT_DATA_ROOT``, else ``<repo>/../shared/datasets/eth_ucy``.

    The root must be a folder holding at least one scene folder. Raises ``DataError`` saying
    where it looked, what it found there and how to set the root.
    """
    if data_root is not None:
        how, path = "--data-root", Path(data_root)
    elif os.environ.get("KAGT_DATA_ROOT"):
        how, path = "$KAGT_DATA_ROOT", Path(os.environ["KAGT_DATA_ROOT"])
    else:
        how, path = "default", default_data_root()
    fix = "Set it with --data-root DIR or the environment variable KAGT_DATA_ROOT=DIR."
    layout = ("A data root holds scene folders, each with train/, val/ and/or test/ "
              "subfolders of trajectory files (the ETH/UCY root: eth, hotel, univ, zara1, "
              "zara2).")
    if not path.is_dir():
        what = "a file, not a folder" if path.exists() else "it does not exist"
        raise DataError(f"data root not found. Looked in:\n  {path} ({how}): {what}\n{layout} "
                        f"{fix}")
    if scene_names(path):
        return path
    if _splits_in(path):
        raise DataError(
            f"data root {path} ({how}) is itself a scene folder (it holds "
            f"{', '.join(s + '/' for s in _splits_in(path))}). Use --data-root {path.parent} "
            f"--scene {path.name}, or evaluate its files with --files {path / 'test'}.")
    raise DataError(f"data root {path} ({how}) holds no scene folder; it holds: "
                    f"{_listing(path)}.\n{layout} {fix}")


def resolve_scenes(root: Path, scenes: str | Sequence[str], split: str | None = None) -> list[str]:
    """``"all"`` (every scene under ``root``; with ``split``, every one that has that split),
    a comma list or a list of names -> names, each checked to exist (a ``DataError`` lists the
    scenes that do)."""
    found = scene_names(root)
    if isinstance(scenes, str):
        if scenes.strip() == "all":
            names = [s for s in found if split is None or (Path(root) / s / split).is_dir()]
            names = names or found  # none has it: split_files names what is missing
        else:
            names = [s.strip() for s in scenes.split(",")]
    else:
        names = list(scenes)
    names = [s for s in names if s]
    if not names:
        raise DataError(f"no scene given; scenes under {root}: {', '.join(found)}")
    missing = [s for s in names if s not in found]
    if missing:
        raise DataError(f"scene(s) {', '.join(missing)} not found under {root}: a scene is a "
                        f"folder there with train/, val/ or test/ inside; scenes found: "
                        f"{', '.join(found) or 'none'}")
    return names


def _trajectory_files(d: Path) -> list[Path]:
    return sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower()
                  in TRAJECTORY_SUFFIXES and not p.name.startswith("."))


def split_files(root: Path, scene: str, split: str) -> list[Path]:
    """The trajectory files of ``<root>/<scene>/<split>/`` in name order; a ``DataError``
    says what is there when the scene, the split folder or its files are missing."""
    if split not in SPLITS:
        raise DataError(f"unknown split {split!r}; expected one of {SPLITS}")
    root = Path(root)
    sd = root / scene
    if not sd.is_dir():
        raise DataError(f"scene {scene!r} not found: no folder {sd}; scenes under {root}: "
                        f"{', '.join(scene_names(root)) or 'none'}")
    d = sd / split
    if not d.is_dir():
        have = _splits_in(sd)
        raise DataError(f"scene {scene!r} has no {split}/ folder ({d}), which this command "
                        f"needs; it has: " + (", ".join(s + "/" for s in have) or
                                              _listing(sd)))
    files = _trajectory_files(d)
    if not files:
        raise DataError(f"split {scene}/{split}: no trajectory files "
                        f"({', '.join('*' + s for s in TRAJECTORY_SUFFIXES)}) in {d}; it "
                        f"holds: {_listing(d)}")
    return files


def collect_files(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """Files named on a command line: each path a trajectory file, or a folder whose
    trajectory files (found recursively, in path order) are taken."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            out.append(p)
        elif p.is_dir():
            got = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower()
                         in TRAJECTORY_SUFFIXES and not q.name.startswith("."))
            if not got:
                raise DataError(f"{p}: no trajectory files "
                                f"({', '.join('*' + s for s in TRAJECTORY_SUFFIXES)}) in it or "
                                f"its subfolders; it holds: {_listing(p)}")
            out.extend(got)
        else:
            raise DataError(f"{p}: no such file or folder")
    if not out:
        raise DataError("no trajectory files given")
    return out


# ----------------------------------------------------------------------------- splits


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
    # The data report of the split's files (kagt_jax.data_report.split_report); None when
    # the split was built by hand.
    report: dict | None = None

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
            self.report,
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
    """Read and window ``files``: the five arrays of a cache entry and each file's stats."""
    pos_l, cnt_l, fi_l, st_l, stats = [], [], [], [], []
    for k, f in enumerate(files):
        pos, counts, starts, st = window_file(read_trajectory_file(f), seq_len, min_peds)
        pos_l.append(pos)
        cnt_l.append(counts)
        fi_l.append(np.full(len(counts), k, dtype=np.int32))
        st_l.append(starts.astype(np.int32))
        stats.append(st)
    pos = np.concatenate(pos_l)  # float64, rounded
    rel = np.zeros_like(pos)
    rel[:, 1:] = pos[:, 1:] - pos[:, :-1]
    arrays = (
        pos.astype(np.float32),
        rel.astype(np.float32),
        np.concatenate(cnt_l).astype(np.int32),
        np.concatenate(fi_l),
        np.concatenate(st_l),
    )
    return arrays, stats


def _consistent(arrays, seq_len: int) -> bool:
    """A cache entry whose arrays fit together (else it is rebuilt)."""
    pos, rel, counts, file_index, starts = arrays
    return bool(pos.ndim == 3 and pos.shape[1:] == (seq_len, 2) and rel.shape == pos.shape
                and counts.ndim == 1 and len(file_index) == len(counts) == len(starts)
                and int(counts.sum()) == len(pos) and (counts >= 1).all()
                and np.isfinite(pos).all() and np.isfinite(rel).all())


def _stats_ok(stats, n_files: int) -> bool:
    from .windows import STATS_KEYS

    return (isinstance(stats, list) and len(stats) == n_files
            and all(isinstance(s, dict) and set(s) == set(STATS_KEYS) for s in stats))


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
    from .data_report import split_report

    cfg = cfg or DataConfig()
    files = [Path(f) for f in files]
    seq_len = cfg.obs_len + cfg.pred_len
    h = hashlib.sha256()
    h.update(json.dumps([CACHE_VERSION, seq_len, cfg.min_peds]).encode())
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
                arrays = tuple(z[k] for k in ("pos", "rel", "counts", "file_index", "starts"))
                notes = [str(x) for x in z["notes"]] if "notes" in z.files else []
                stats = json.loads(str(z["stats"])) if "stats" in z.files else None
            if not _consistent(arrays, seq_len) or not _stats_ok(stats, len(files)):
                arrays = None
        except Exception:  # a corrupt cache entry is rebuilt, never trusted
            arrays = None
    if arrays is None:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DataWarning)
            arrays, stats = _process(files, seq_len, cfg.min_peds)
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
                                         arrays, strict=True)), notes=np.array(notes, dtype=str),
                         stats=np.array(json.dumps(stats)))
                os.replace(tmp, cache)
            except OSError:
                pass  # a read-only cache location only costs speed
    for note in notes:
        k, rest = note.split("|", 1)
        warnings.warn(f"{files[int(k)]}{rest}" if k != "-" else rest, DataWarning, stacklevel=2)
    pos, rel, counts, file_index, starts = arrays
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
    )


def report_text(report: dict) -> str:
    from .data_report import format_report

    return format_report(report)
