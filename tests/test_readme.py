"""The README's Python examples run as written (each ```python block, in a fresh folder)."""

import ast
import json
import re
import runpy
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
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


def test_the_main_job_prints_the_readme_table_on_hotel(tmp_path, capsys):
    """The README's first table is the main job's output (results/main_job/eval.json, via
    bin/report.py; test_report checks that render): the main job's command run again on
    HOTEL alone prints the same numbers to the digits the README shows."""
    from kagt_jax.commands import eval as eval_cli  # bin/eval.py
    from kagt_repro.front import BEGIN, END, MAIN_JOB, MAIN_JOB_ARGS, SERVED_LABELS

    committed = json.loads((RESULTS / MAIN_JOB).read_text())
    assert MAIN_JOB_ARGS in README.read_text()  # the README's main job is this command
    args = MAIN_JOB_ARGS.replace("--scene all", "--scene hotel").split()
    out = tmp_path / "hotel.json"
    assert eval_cli.main([*args, "--json", str(out)]) in (0, None)
    fresh = json.loads(out.read_text())["models"]
    printed = capsys.readouterr().out
    assert set(fresh) == set(committed["models"])
    block = README.read_text().split(BEGIN)[1].split(END)[0]
    table = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[2]
             for line in block.splitlines() if line.startswith("| ")}
    for name, m in fresh.items():
        got, want = m["scenes"]["hotel"], committed["models"][name]["scenes"]["hotel"]
        for k in ("ade", "fde"):
            # the same program on another CPU: float32 rounding apart at most
            assert abs(got[k] - want[k]) < 2e-3, (name, k, got[k], want[k])
            assert f"{got[k]:.4f}" in printed
        cell = table[SERVED_LABELS[name]]  # the README's HOTEL cell of this model's row
        near_a_boundary = any(abs((got[k] * 100) % 1 - 0.5) < 0.2 for k in ("ade", "fde"))
        assert near_a_boundary or cell == f"{got['ade']:.2f} / {got['fde']:.2f}", (name, cell)


def test_the_guide_gives_the_readme_s_two_commands():
    from kagt_repro.front import MAIN_JOB_ARGS

    guide = (README.parent / "docs" / "guide.md").read_text()
    readme = README.read_text()
    for text in (readme, guide):
        cmds = re.findall(r"```bash\n(python3 -m venv .*?)\n```", text)
        assert cmds and cmds[0].endswith("python bin/eval.py " + MAIN_JOB_ARGS), cmds
        assert "```bash\nbash .ci/run\n```" in text
    assert re.findall(r"```bash\n(python3 -m venv .*?)\n```", guide)[0] == \
        re.findall(r"```bash\n(python3 -m venv .*?)\n```", readme)[0]
