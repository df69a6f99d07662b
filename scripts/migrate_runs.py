"""Bring run folders written by older versions of kagt-jax to today's format, in place.

    python scripts/migrate_runs.py results/runs runs/        # every run folder below these
    python scripts/migrate_runs.py --check results/          # list what would change; exit 1 if any

Two migrations, each done once per folder (a migrated folder is left as it is):

- **config**: a ``config.json`` (and ``format.json``'s ``config``) written before the KAGT
  readings were options lacks ``model.attn_act``, ``attn_distance``, ``spatial_norm`` and
  ``train.mmd_form``: such a run was trained with the committed study's reading
  (``kagt_repro.readings``' "study"); one written before packed rows (2026-12-22)
  lacks ``train.packing`` and was trained with the bucketed trainer. Those values
  (``LEGACY``) are written in; nothing else changes. The library refuses such a config
  (``kagt_jax.config.REQUIRED_RUN_FIELDS``) rather than read it with today's defaults.
- **checkpoints**: a training folder of format 1 or 2 (``ckpt/latest/<epoch>`` and
  ``ckpt/best/<epoch>``, orbax's StandardCheckpointer, format 2 with one checksum file per
  checkpoint) is moved into format 3 (one CheckpointManager, ``checkpoints/<epoch>``): every
  epoch it holds is verified against its checksum (format 2), restored and saved again as a
  committed checkpoint, then ``ckpt/`` and its checksums are removed. The library reads and
  resumes only format 3.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from kagt_jax.config import REQUIRED_RUN_FIELDS

# What a run folder without these fields was trained with: the committed study's KAGT reading
# and the bucketed trainer (tests/repro/test_readings.py checks them against
# kagt_repro.readings' LEGACY_READING and LEGACY_TRAIN).
LEGACY = {"model": {"attn_act": "inner", "attn_distance": False, "spatial_norm": "bn"},
          "train": {"mmd_form": "squared", "packing": "buckets"}}


def fill_legacy(table: dict) -> list[str]:
    """Write the legacy values of ``REQUIRED_RUN_FIELDS`` that ``table`` (a config as
    ``Config.to_dict`` wrote it) lacks into it; returns the fields written."""
    added = []
    for sec, k in REQUIRED_RUN_FIELDS:
        if isinstance(table.get(sec), dict) and k not in table[sec]:
            table[sec][k] = LEGACY[sec][k]
            added.append(f"{sec}.{k}")
    return added


def migrate_config(folder: Path, write: bool = True) -> list[str]:
    """``fill_legacy`` on ``folder``'s config.json and format.json; returns what changed."""
    out = []
    p = folder / "config.json"
    if p.is_file():
        table = json.loads(p.read_text())
        added = fill_legacy(table)
        if added:
            out.append(f"config.json: {', '.join(added)}")
            if write:
                p.write_text(json.dumps(table, indent=2))
    f = folder / "format.json"
    if f.is_file():
        fmt = json.loads(f.read_text())
        if isinstance(fmt.get("config"), dict):
            added = fill_legacy(fmt["config"])
            if added:
                out.append(f"format.json: {', '.join(added)}")
                if write:
                    f.write_text(json.dumps(fmt, indent=1))
    return out


def _legacy_epochs(folder: Path, which: str) -> list[int]:
    d = folder / "ckpt" / which
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.is_dir() else []


def _legacy_restore(folder: Path, which: str, epoch: int, like, fmt: int):
    """The state of ``ckpt/<which>/<epoch>``, verified against ``checksums/<which>-<epoch>
    .json`` (required from format 2 on)."""
    import orbax.checkpoint as ocp

    from kagt_jax.training.checkpoint_spec import CheckpointError, abstract, check_fits
    from kagt_jax.training.rundir import digest

    d = folder / "ckpt" / which / str(epoch)
    sums = folder / "checksums" / f"{which}-{epoch}.json"
    if sums.is_file():
        want, have = json.loads(sums.read_text()), digest(d)
        bad = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if bad:
            raise CheckpointError(f"checkpoint {d} is damaged: {bad[0]} differs from its "
                                  f"checksum ({len(bad)} file(s)); not migrated")
    elif fmt >= 2:
        raise CheckpointError(f"checkpoint {d} has no checksum file ({sums}); not migrated")
    with ocp.StandardCheckpointer() as ck:
        check_fits(d, ck.metadata(d / "default").item_metadata, like)
        return ck.restore(d / "default", abstract(like))


def migrate_checkpoints(folder: Path, write: bool = True) -> list[str]:
    """Move a format-1/2 folder into format 3 (module docstring); returns what changed."""
    if not (folder / "ckpt").is_dir() or (folder / "checkpoints").is_dir():
        return []
    epochs = {w: _legacy_epochs(folder, w) for w in ("best", "latest")}
    what = [f"ckpt/{w}/{e} -> checkpoints/{e}" for w, es in epochs.items() for e in es]
    if not write:
        return what
    from kagt_jax.training.rundir import RunDir, state_template

    run = RunDir(folder)
    fmt = run.format_version()
    cfg = run.read_config()
    like = state_template(cfg)
    rows = {h["epoch"]: h for h in run.read_history()}
    try:
        for which, es in epochs.items():
            for e in es:
                if e in rows and e not in run.epochs():
                    run.save(e, _legacy_restore(folder, which, e, like, fmt), rows[e]["val_loss"])
                    run.commit()
    finally:
        run.close()
    shutil.rmtree(folder / "ckpt")
    for w, es in epochs.items():
        for e in es:
            (folder / "checksums" / f"{w}-{e}.json").unlink(missing_ok=True)
    run.write_config(cfg)  # format.json: today's version
    return what


def run_folders(roots) -> list[Path]:
    """Every folder below ``roots`` (or a root itself) that holds a config.json."""
    out = []
    for r in map(Path, roots):
        out += [p.parent for p in sorted(r.rglob("config.json"))] if r.is_dir() else []
    return sorted(set(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("roots", nargs="+", help="run folders, or folders to search for them")
    ap.add_argument("--check", action="store_true",
                    help="only list what would change (exit 1 if anything would)")
    a = ap.parse_args(argv)
    folders = run_folders(a.roots)
    if not folders:
        print(f"no run folder (config.json) under {', '.join(a.roots)}", file=sys.stderr)
        return 2
    changed = 0
    for f in folders:
        # the config first: reading a format-1/2 folder's config needs its fields
        what = migrate_config(f, not a.check) + migrate_checkpoints(f, not a.check)
        if what:
            changed += 1
            print(f"{f}: {'; '.join(what)}")
    verb = "would change" if a.check else "migrated"
    print(f"{len(folders)} run folder(s), {changed} {verb}")
    return 1 if a.check and changed else 0


if __name__ == "__main__":
    sys.exit(main())
