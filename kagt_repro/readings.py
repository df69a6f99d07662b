"""The KAGT readings of the paper reproduction (docs/decisions.md, "KAGT readings"): the
model and training fields each reading sets, by name, and the run-folder tag of the Tables'
runs trained for a reading after the committed study.

The library (``kagt_jax``) has the fields as plain options (``ModelConfig.attn_act``,
``attn_distance``, ``spatial_norm``; ``TrainConfig.mmd_form``) whose defaults are the reading
the screening chose, ``DEFAULT_READING`` (tests/repro/test_readings.py checks that they
agree); the names are the reproduction's.
"""

from __future__ import annotations

# "study": the committed study's (configs/kagt_study.toml); "ra" / "rb": the screened
# candidates (configs/repro/screen_ra.toml, screen_rb.toml).
READINGS = {
    "study": {"model": {"attn_act": "inner", "attn_distance": False, "spatial_norm": "bn"},
              "train": {"mmd_form": "squared"}},
    "ra": {"model": {"attn_act": "block", "attn_distance": False, "spatial_norm": "residual"},
           "train": {"mmd_form": "unsquared"}},
    "rb": {"model": {"attn_act": "block", "attn_distance": True, "spatial_norm": "residual"},
           "train": {"mmd_form": "unsquared"}},
}
DEFAULT_READING = "rb"
# Run folders written before the readings were options were trained with this reading, and
# those written before packed rows (2026-12-22) with LEGACY_TRAIN: scripts/migrate_runs.py
# writes both into such a folder's config.json.
LEGACY_READING = "study"
LEGACY_TRAIN = {"packing": "buckets"}


def tables_tag(reading: str) -> str:
    """The name suffix of the study runs trained for KAGT reading ``reading`` after the
    committed study (``<scene>-<variant>-a<alpha>-s<seed>-<reading>_tables``)."""
    return f"{reading}_tables"


def reading_fields(reading: str) -> tuple[tuple, tuple]:
    """``(model, train)`` of ``reading`` as ``(name, value)`` pairs: ``RunSpec``'s
    ``model`` and ``train`` overrides."""
    r = READINGS[reading]
    return tuple(r["model"].items()), tuple(r["train"].items())


__all__ = ["DEFAULT_READING", "LEGACY_READING", "LEGACY_TRAIN", "READINGS", "reading_fields",
           "tables_tag"]
