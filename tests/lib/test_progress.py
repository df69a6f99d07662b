"""What a user waiting on training and evaluation sees (issue 51): a line before the first
compile, epochs counted from 1 with elapsed time and ETA, a tqdm bar on a terminal, nothing
under --quiet."""

import io
import sys

from kagt_jax.training.progress import Progress, _clock


def _row(epoch):
    return {"epoch": epoch, "train_loss": 1.0, "val_loss": 0.5, "lr": 0.01,
            "windows_per_s": 100.0}


class _Err(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self._tty = tty

    def isatty(self):
        return self._tty


def test_a_log_file_gets_the_compile_line_and_numbered_lines_with_eta(monkeypatch):
    err = _Err(tty=False)
    monkeypatch.setattr(sys, "stderr", err)
    bar = Progress(25, every=10)
    bar.compiling("the base training and validation programs", "/tmp/xla")
    for e in range(25):
        bar.update(_row(e))
    bar.close()
    lines = err.getvalue().splitlines()
    assert lines[0].startswith("compiling the base training") and "/tmp/xla" in lines[0]
    # the first, every tenth and the last epoch, counted from 1
    assert [x.split()[1] for x in lines[1:]] == ["1/25", "10/25", "20/25", "25/25"]
    assert "compiling included" in lines[1]  # no ETA from the epoch that compiled
    assert all("elapsed" in x and "left)" in x for x in lines[2:])
    assert lines[-1].endswith("0:00 left)")


def test_a_resumed_run_counts_from_its_first_new_epoch(monkeypatch):
    err = _Err(tty=False)
    monkeypatch.setattr(sys, "stderr", err)
    bar = Progress(30, every=10, start=12)
    for e in range(12, 30):
        bar.update(_row(e))
    assert [x.split()[1] for x in err.getvalue().splitlines()] == ["13/30", "20/30", "30/30"]


def test_a_terminal_gets_a_tqdm_bar_and_quiet_gets_nothing(monkeypatch):
    err = _Err(tty=True)
    monkeypatch.setattr(sys, "stderr", err)
    bar = Progress(3)
    assert type(bar.bar).__module__.startswith("tqdm")
    bar.compiling("x", None)
    for e in range(3):
        bar.update(_row(e))
    bar.close()
    out = err.getvalue()
    assert "no compilation cache" in out and "3/3" in out and "loss 1.0000" in out
    quiet = _Err(tty=True)
    monkeypatch.setattr(sys, "stderr", quiet)
    q = Progress(3, enabled=False)
    q.compiling("x", None)
    q.update(_row(0))
    q.close()
    assert quiet.getvalue() == "" and q.bar is None


def test_clock():
    assert (_clock(0), _clock(61.4), _clock(3600 + 62)) == ("0:00", "1:01", "1:01:02")
