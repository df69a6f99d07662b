"""TensorBoard event files (issue 21): a training run writes them, and they read back as
the same numbers as metrics.jsonl (read with tensorboardX's own Event proto, no TensorFlow)."""

import json
import struct

import pytest

from kagt_jax.training.events import TAGS, EventLog
from kagt_jax.training.loop import train

from smoke_config import SMOKE

event_pb2 = pytest.importorskip("tensorboardX.proto.event_pb2")


def read_scalars(folder) -> dict:
    """``{tag: {step: value}}`` from every event file under ``folder`` (TFRecord framing:
    u64 length, u32 crc, the Event proto, u32 crc)."""
    out: dict = {}
    for f in sorted(folder.glob("events.out.tfevents.*")):
        raw = f.read_bytes()
        i = 0
        while i < len(raw):
            (n,) = struct.unpack("<Q", raw[i:i + 8])
            ev = event_pb2.Event.FromString(raw[i + 12:i + 12 + n])
            i += 12 + n + 4
            for v in ev.summary.value:
                out.setdefault(v.tag, {})[ev.step] = v.simple_value
    return out


def test_a_training_run_writes_its_curves_as_event_files(tmp_path):
    cfg = SMOKE.replace(model={"variant": "base"}, train={"alpha": 0.0})
    train(cfg, tmp_path / "run", progress=False, tensorboard=True)
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    got = read_scalars(tmp_path / "run" / "tb")
    for key, tag in TAGS.items():
        if rows[0][key] is None:  # the Base has no MMD term: no scalar
            assert tag not in got
            continue
        assert set(got[tag]) == {0, 1}, tag
        for r in rows:
            assert got[tag][r["epoch"]] == pytest.approx(r[key], rel=1e-6), (tag, r["epoch"])


def test_disabled_event_log_writes_nothing(tmp_path):
    log = EventLog(tmp_path / "tb", enabled=False)
    log.write({"epoch": 0, "train_loss": 1.0})
    log.close()
    assert not (tmp_path / "tb").exists()
