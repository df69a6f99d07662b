"""The streaming example (issue 54) runs as written: newcomers, a lost track, a moving robot."""

import importlib.util
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "stream.py"


def test_the_streaming_example_forecasts_everyone_it_can(capsys):
    spec = importlib.util.spec_from_file_location("stream_example", EXAMPLE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--ticks", "20"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert len(lines) == 21 and lines[0].startswith("tick   0:")  # a line a tick, a summary
    assert "'padded'" in out  # newcomers were forecast from short histories
    assert "'gap'" in lines[16]  # the occluded track back after six ticks, one position
    assert "'padded'" in lines[17]  # ... and forecast again from its new positions
    assert lines[-1].startswith("every pedestrian seen 2+ ticks in a row forecast: True")
