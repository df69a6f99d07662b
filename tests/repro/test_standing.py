"""docs/forecaster.md's field table (kagt_repro.standing): ours is the mean over the seeds
that cover every scene, the published AVG the mean of their scenes, the gaps by hand."""

import json

from kagt_jax.config import SCENES
from kagt_repro.standing import ours, section


def _runs(tmp_path, values):
    for seed, per in values.items():
        for sc, (a, f) in per.items():
            d = tmp_path / f"{sc}-st_graph-a0.3-s{seed}-rb_tables"
            d.mkdir()
            (d / "sample_set.json").write_text(json.dumps({"test": {"ade": a, "fde": f}}))


def test_the_field_table_by_hand(tmp_path):
    full = {sc: (0.1 * (i + 1), 0.2 * (i + 1)) for i, sc in enumerate(SCENES)}
    _runs(tmp_path, {0: full, 1: {sc: (a + 0.1, f + 0.1) for sc, (a, f) in full.items()},
                     2: {"eth": (9.0, 9.0)}})  # seed 2 lacks four scenes: left out
    seeds, o = ours(tmp_path)
    assert seeds == [0, 1] and abs(o["eth"][0] - 0.15) < 1e-12 and abs(o["zara2"][1] - 1.05) < 1e-12
    pub = tmp_path / "pub.json"
    pub.write_text(json.dumps({"scenes": list(SCENES), "methods": [
        {"method": "A", "year": 2020, "note": "", "ade": [0.1] * 5, "fde": [0.3] * 5},
        {"method": "B", "year": 2021, "note": "x", "ade": [0.5, 0.1, 0.1, 0.1, 0.1],
         "fde": [0.1] * 5}]}))
    text = "\n".join(section(tmp_path, pub))
    assert "| B (2021) | 0.50 / 0.10 | 0.10 / 0.10 |" in text and "| 0.18 / 0.10 | x |" in text
    assert "| **kagt_plus (here)** | 0.15 / 0.25 |" in text and "seeds 0, 1," in text
    # ETH: ours 0.15 / 0.25 against the best 0.10 / 0.10
    assert "ETH +0.05 / +0.15" in text
    assert section(tmp_path / "none", pub) == []
