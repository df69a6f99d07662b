"""The README's Python examples run as written (each ```python block, in a fresh folder)."""

import ast
import json
import re
import runpy
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[2] / "README.md"
RESULTS = README.parent / "results"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_its_examples():
    assert len(BLOCKS) == 5  # evaluate, train, the vmapped sweep, own data, Predictor


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_example_runs_as_written(i, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    script = tmp_path / f"readme_{i}.py"
    script.write_text(BLOCKS[i])
    runpy.run_path(str(script), run_name="__main__")
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    CHECKS[i](printed, tmp_path)


def _evaluate_check(printed, _):
    """Block 1: the served kagt's and CV's hotel ADE, as the committed numbers give them."""
    from kagt_jax.evaluation.sources import pretrained_run

    got = ast.literal_eval(printed)
    run = RESULTS / "runs" / pretrained_run("kagt", "hotel").name  # the bundled pick's record
    committed = json.loads((run / "result.json").read_text())
    # the committed number was drawn with the first random streams (``streams`` 1): the same
    # model and protocol, other noise, so within sampling noise (best of 20 over hotel's
    # pedestrians: a few mm); CV draws nothing and must agree to the digit
    assert committed.get("streams", 1) == 1
    assert abs(got["kagt"] - committed["ade"]) < 0.01
    cv = json.loads((RESULTS / "baselines" / "fan.json").read_text())
    assert got["cv"] == round(cv["models"]["cv"]["scenes"]["hotel"]["ade"], 3)


def _train_check(printed, tmp):
    """Block 2: the best epoch and validation NLL it prints are the run folder's."""
    epoch, val = printed.split()
    best = json.loads((tmp / "runs" / "readme-hotel" / "best.json").read_text())
    assert int(epoch) == best["epoch"] and float(val) == pytest.approx(best["val_loss"], rel=1e-6)
    assert 0 <= int(epoch) < 2 and -5.0 < float(val) < 5.0


def _sweep_check(printed, _):
    """Block 3: one member per alpha, in order, each with a finite validation NLL."""
    got = ast.literal_eval(printed)
    assert [a for a, _ in got] == [0.1, 0.3, 0.5]
    assert all(-5.0 < v < 5.0 for _, v in got)


def _own_data_check(printed, _):
    """Block 4: two walkers at 1 m/s in straight lines: a small but non-zero best-of-20 ADE."""
    assert 0.0 < float(printed) < 0.3


def _predictor_check(printed, _):
    assert printed == "(20, 3, 12, 2) (3, 12, 2)"


CHECKS = [_evaluate_check, _train_check, _sweep_check, _own_data_check, _predictor_check]
