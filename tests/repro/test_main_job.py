"""The README's main job (``kagt_repro.front``): its table is the job's output, and the
README and the guide give its two commands."""

import json
import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"
RESULTS = README.parent / "results"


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

