"""Flags that several commands share: pixel data and frame rates (``kagt_jax.data.convert``).

``add_conversion(parser)`` adds ``--homography FILE``, ``--scale M_PER_PX``, ``--frame-step K``
and ``--fps F``; ``conversion(args)`` turns them into ``DataConfig`` fields (a dict, empty
when none is given; a ``ValueError`` for a bad combination).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from kagt_jax.errors import UserError


def floats(s: str) -> list[float]:
    """An argparse ``type``: ``"0.1,0.3"`` -> ``[0.1, 0.3]``."""
    return [float(x) for x in s.split(",") if x.strip()]


def ints(s: str) -> list[int]:
    """An argparse ``type``: ``"0,1,2"`` -> ``[0, 1, 2]``."""
    return [int(x) for x in s.split(",") if x.strip()]


def add_conversion(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("pixel data and frame rates")
    px = g.add_mutually_exclusive_group()
    px.add_argument("--homography", default=None, metavar="FILE",
                    help="positions are pixels: a 3x3 image-to-world homography (ETH H.txt "
                         "convention: [X, Y, W] = H [x, y, 1], metres X/W, Y/W)")
    px.add_argument("--scale", type=float, default=None, metavar="M_PER_PX",
                    help="positions are pixels: metres per pixel")
    fr = g.add_mutually_exclusive_group()
    fr.add_argument("--frame-step", type=int, default=None, metavar="K",
                    help="keep every K-th frame of each file's frame grid (e.g. 10 for 25 fps)")
    fr.add_argument("--fps", type=float, default=None,
                    help="the files' frame rate: keep the frames 0.4 s apart (fps * 0.4 must "
                         "be whole)")


def conversion(a) -> dict:
    from kagt_jax.data.convert import frame_step_for

    out: dict = {}
    if a.homography is not None:
        out["homography"] = str(Path(a.homography).resolve())
    if a.scale is not None:
        if not a.scale > 0:
            raise UserError(f"--scale must be > 0 metres per pixel (got {a.scale})")
        out["scale"] = float(a.scale)
    if a.frame_step is not None:
        if a.frame_step < 1:
            raise UserError(f"--frame-step must be >= 1 (got {a.frame_step})")
        out["frame_step"] = int(a.frame_step)
    if a.fps is not None:
        out["frame_step"] = frame_step_for(a.fps)
    return out


def window_rule(a) -> dict:
    """``{"min_peds": N}`` for ``--min-peds N`` (checked), else ``{}``."""
    if getattr(a, "min_peds", None) is None:
        return {}
    if a.min_peds < 1:
        raise UserError(f"--min-peds must be >= 1 (got {a.min_peds})")
    return {"min_peds": int(a.min_peds)}


def add_backend(p: argparse.ArgumentParser) -> None:
    """``--backend local|ray`` and ``--address`` (``kagt_jax.training.backends``)."""
    from kagt_jax.training.backends import BACKENDS

    g = p.add_argument_group("where the runs train")
    g.add_argument("--backend", default="local", choices=list(BACKENDS),
                   help="local: this machine's cores (default); ray: one Ray task per run "
                        "(pip install -e '.[cluster]'; the runs root must be a folder every "
                        "node shares)")
    g.add_argument("--address", default=None,
                   help="with --backend ray: 'auto' (the cluster this machine joined with "
                        "'ray start'), HOST:PORT of a head, or none: a Ray instance on this "
                        "machine with --workers CPUs")


def backend_kw(a) -> dict:
    if a.address is not None and a.backend != "ray":
        raise UserError("--address needs --backend ray")
    return {"backend": a.backend, "address": a.address}


class ProgressBar:
    """A tqdm bar over ``total`` steps on stderr while a command scores (``bin/eval.py``):
    only on a terminal and without ``--quiet`` (a log file gets the tables alone). Its
    ``step(label)`` is ``evaluate``'s ``progress`` callback."""

    def __init__(self, total: int, desc: str, quiet: bool = False, stream=None,
                 unit: str = "cell"):
        import sys

        stream = stream or sys.stderr
        self.bar = None
        if not quiet and total > 0 and stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit=unit, file=stream,
                            dynamic_ncols=True, leave=False)

    def step(self, label: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(label, refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def files_name(paths) -> str:
    """The column name of a --files test set: the folder's or file's name, else 'files'."""
    from kagt_jax.data import SPLITS

    if len(paths) == 1:
        p = Path(paths[0]).resolve()
        if p.is_dir():  # a split folder is named after its scene
            return p.parent.name if p.name in SPLITS else p.name
        return p.stem
    return "files"
