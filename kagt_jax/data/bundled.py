"""The ETH/UCY split shipped with the package (``kagt_jax/assets/eth_ucy``), laid out as a
data root.

``files/`` holds each distinct trajectory file once and ``SHA256SUMS`` every path of the
leave-one-out layout (``<scene>/<split>/<file>``) with its checksum (the assets' README).
``bundled_root()`` builds ``<cache>/eth_ucy-<digest>/`` from them the first time (copies, so
that an edit there cannot touch the package; every checksum verified; built in a temporary
folder and renamed, so a reader never sees half a layout) and returns it; later calls return
the same folder at once.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import warnings
from pathlib import Path

from kagt_jax.errors import DataError
from kagt_jax.runtime import data_cache_dir

ASSETS = Path(__file__).resolve().parent.parent / "assets" / "eth_ucy"
MANIFEST = ASSETS / "SHA256SUMS"


def manifest() -> list[tuple[str, str]]:
    """``[(sha256, "<scene>/<split>/<file>")]`` of the bundled layout."""
    out = []
    for i, line in enumerate(MANIFEST.read_text().splitlines(), 1):
        if line.strip():
            try:
                digest, path = line.split(None, 1)
            except ValueError:
                raise DataError(f"{MANIFEST}, line {i}: expected 'sha256  path'") from None
            out.append((digest, path.strip().removeprefix("./")))
    return out


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def bundled_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """The bundled ETH/UCY data root (see the module docstring)."""
    if not MANIFEST.is_file():
        raise DataError(f"the bundled ETH/UCY data is missing ({MANIFEST} not found): the "
                        "package was installed without its data; set --data-root DIR or "
                        "KAGT_DATA_ROOT=DIR")
    tag = hashlib.sha256(MANIFEST.read_bytes()).hexdigest()[:12]
    base = Path(cache_dir) if cache_dir is not None else data_cache_dir()
    root = base / f"eth_ucy-{tag}"
    if (root / ".complete").is_file():
        return root
    try:
        base.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".eth_ucy-{tag}-", dir=base))
    except OSError as e:  # the cache is an optimisation: lay the data out elsewhere
        fallback = Path(tempfile.gettempdir()) / f"kagt-jax-{os.getuid()}"
        if cache_dir is not None or base == fallback:
            raise DataError(f"cannot lay out the bundled ETH/UCY data in {base} "
                            f"({e.strerror or e}); set KAGT_CACHE_DIR to a writable folder, "
                            "or KAGT_DATA_ROOT / --data-root to a data root") from None
        _warn_once(f"the cache folder {base} cannot be written ({e.strerror or e}): the "
                   f"bundled data is laid out in {fallback} instead (set KAGT_CACHE_DIR to "
                   "a writable folder)")
        return bundled_root(fallback)
    return _lay_out(tmp, root, tag)


_WARNED: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, stacklevel=3)


def _lay_out(tmp: Path, root: Path, tag: str) -> Path:
    """Copy and check the bundled files into ``tmp``, then rename it to ``root``."""
    try:
        checked: dict[str, str] = {}
        for digest, rel in manifest():
            src = ASSETS / "files" / Path(rel).name
            if src not in checked:
                if not src.is_file():
                    raise DataError(f"bundled file {src} is missing (listed in {MANIFEST})")
                checked[src] = sha256(src)
            if checked[src] != digest:
                raise DataError(f"bundled file {src}: checksum {checked[src][:12]}... does not "
                                f"match {MANIFEST} ({digest[:12]}... for {rel})")
            dst = tmp / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dst)
        (tmp / ".complete").write_text(tag + "\n")
        try:
            tmp.rename(root)
        except OSError:  # another process finished first: keep its layout
            if not (root / ".complete").is_file():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return root
