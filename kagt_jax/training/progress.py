"""Training progress on stderr (``Progress``): what a user waiting on ``train`` sees."""

from __future__ import annotations

import sys
import time


class Progress:
    """Training progress on stderr: a tqdm bar (elapsed time, ETA, the epoch's numbers) on a
    terminal; one plain line per ``every`` epochs (and the first and last) otherwise, with
    the elapsed time and the ETA, so a log file shows them too. Epochs are counted from 1,
    as everything a user reads counts them. ``start``: the epoch a resumed run starts at.
    Before the first epoch, one line says that it compiles (``compiling``)."""

    def __init__(self, total: int, enabled: bool = True, every: int = 10, start: int = 0):
        self.total, self.enabled, self.every, self.start = total, enabled, every, start
        self.tty = sys.stderr.isatty()
        self.t0 = self.t1 = time.perf_counter()  # t1: the end of the first (compiling) epoch
        self.bar = None
        if enabled and self.tty:
            from tqdm import tqdm  # the one progress-bar library (pyproject)

            self.bar = tqdm(total=total, initial=start, desc="epoch", unit="epoch",
                            file=sys.stderr, dynamic_ncols=True, leave=True)

    def compiling(self, what: str, cache) -> None:
        """The line before the first epoch: what compiles, and where it is cached."""
        if not self.enabled:
            return
        where = (f"cached in {cache} for later runs" if cache
                 else "no compilation cache: every run compiles again")
        msg = (f"compiling {what} (the first epoch: about a minute on a 2-core CPU with an "
               f"empty cache, seconds with a warm one; {where})")
        (self.bar.write(msg, file=sys.stderr) if self.bar is not None
         else print(msg, file=sys.stderr, flush=True))

    def update(self, row: dict) -> None:
        if not self.enabled:
            return
        e = row["epoch"] + 1
        stats = (f"loss {row['train_loss']:.4f} val {row['val_loss']:.4f} lr {row['lr']:g} "
                 f"{row['windows_per_s']:.0f} win/s")
        if self.bar is not None:
            self.bar.set_postfix_str(stats, refresh=False)
            self.bar.update(1)
            return
        now = time.perf_counter()
        if e == self.start + 1:  # the first epoch compiles: the ETA starts after it
            self.t1 = now
        if e % self.every == 0 or e == self.total or e == self.start + 1:
            if e == self.start + 1:
                eta = "compiling included" if e < self.total else "0:00 left"
            else:
                per = (now - self.t1) / (e - self.start - 1)
                eta = f"{_clock(per * (self.total - e))} left"
            print(f"epoch {e}/{self.total} {stats} ({_clock(now - self.t0)} elapsed, {eta})",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _clock(s: float) -> str:
    """``s`` seconds as ``m:ss`` (``h:mm:ss`` from an hour)."""
    s = int(round(s))
    h, m = divmod(s // 60, 60)
    return f"{h}:{m:02d}:{s % 60:02d}" if h else f"{m}:{s % 60:02d}"
