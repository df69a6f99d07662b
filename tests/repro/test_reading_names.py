"""The reproduction's KAGT readings (``kagt_repro.readings``) against the library: today's
defaults are the chosen reading, the migration script writes the study's reading and the
bucketed trainer, the golden and the readings tests' literal study reading is the study's."""

import importlib.util
from pathlib import Path

from kagt_jax.config import REQUIRED_RUN_FIELDS, Config
from kagt_repro.readings import DEFAULT_READING, LEGACY_READING, LEGACY_TRAIN, READINGS

REPO = Path(__file__).resolve().parents[2]


def _module(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_defaults_are_the_chosen_reading():
    c = Config()
    for sec, fields in READINGS[DEFAULT_READING].items():
        for k, v in fields.items():
            assert getattr(getattr(c, sec), k) == v, (sec, k)


def test_the_migration_writes_the_legacy_reading_and_trainer():
    legacy = _module(REPO / "scripts" / "migrate_runs.py").LEGACY
    want = {sec: dict(f) for sec, f in READINGS[LEGACY_READING].items()}
    want["train"].update(LEGACY_TRAIN)
    assert legacy == want
    # the fields the library requires are exactly those the legacy values fill
    assert sorted(REQUIRED_RUN_FIELDS) == sorted((s, k) for s, f in want.items() for k in f)


def test_the_library_tests_literal_study_reading_is_the_study_reading():
    study = READINGS["study"]
    golden = _module(REPO / "tests" / "lib" / "test_golden.py")
    assert golden.STUDY == study and golden.RB == READINGS["rb"]
