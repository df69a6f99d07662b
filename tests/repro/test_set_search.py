"""The set head's search (``kagt_repro.set_search``): a trial's reports and the choice rule,
without Ray (the search itself runs on Ray Tune: ``python bin/search.py``)."""

import json

import numpy as np

from kagt_repro import set_search as ss


def _cell(rng, P, F=95, T=12):
    gt = np.cumsum(rng.normal(0.4, 0.1, (P, T, 2)), axis=1).astype(np.float32)
    return {"feats": rng.normal(size=(P, F)).astype(np.float32), "gt": gt,
            "v": gt[:, 0].astype(np.float32)}


def test_a_trial_reports_the_mean_over_cells_each_epoch(monkeypatch, tmp_path):
    rng = np.random.default_rng(0)
    data = {c: (_cell(rng, 300), _cell(rng, 50)) for c in (("a", 0), ("b", 0))}
    asked = []

    def fake(scene, seed, copies, cache, runs=None):
        asked.append((scene, seed, copies))
        return data[(scene, seed)]

    monkeypatch.setattr(ss, "cell_data", fake)
    point = {**ss.default_point(), "epochs": 3, "batch": 128, "hidden": 32, "copies": 1}
    reps = list(ss.score_epochs(point, [("a", 0), ("b", 0)], tmp_path))
    assert [r["epoch"] for r in reps] == [1, 2, 3] and asked == [("a", 0, 1), ("b", 0, 1)]
    for i, r in enumerate(reps):
        assert np.isclose(r["score"], r["val_ade"] + r["val_fde"])
        assert r["best_score"] == min(x["score"] for x in reps[:i + 1])
    # the mean of the two cells' own fits
    alone = list(ss.score_epochs(point, [("a", 0)], tmp_path))
    other = list(ss.score_epochs(point, [("b", 0)], tmp_path))
    pairs = zip(alone, other, strict=True)
    np.testing.assert_allclose([r["val_ade"] for r in reps],
                               [(x["val_ade"] + y["val_ade"]) / 2 for x, y in pairs], rtol=1e-6)


def _row(score, **kw):
    return {**ss.default_point(), **kw, "epochs_run": 30, "best_score": score, "best_epoch": 9,
            "val_ade": score / 3, "val_fde": 2 * score / 3}


def test_the_rule_keeps_todays_config_without_a_margin(tmp_path):
    rows = [_row(0.480, hidden=512), _row(0.483), _row(0.6, hidden=128)]
    out = json.loads((ss.write_results(rows, tmp_path) / "chosen.json").read_text())
    assert out["kept_default"] and out["config"] == ss.default_point()
    rows = [_row(0.470, hidden=512), _row(0.483)]
    out = json.loads((ss.write_results(rows, tmp_path) / "chosen.json").read_text())
    assert not out["kept_default"] and out["config"]["hidden"] == 512
    assert json.loads((tmp_path / "trials.json").read_text()) == rows
    assert "| 1 | 512 |" in ss.render(rows)
