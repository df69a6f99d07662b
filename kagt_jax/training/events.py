"""TensorBoard event files beside ``metrics.jsonl``, through ``tensorboardX``.

``EventLog(run_folder / "tb", enabled)`` writes each committed epoch's row of
``metrics.jsonl`` as scalars (``TAGS``: train loss, NLL and MMD, validation NLL, learning
rate, epoch time, throughput), at step = epoch. ``tensorboardX`` is an optional extra
(``pip install -e ".[tensorboard]"``): ``enabled=None`` writes when it is installed and
does nothing otherwise, ``True`` without it is an ``ImportError`` that says what to install.
Open the curves with ``tensorboard --logdir runs/`` (the ``tensorboard`` package, or any
viewer of event files).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

TAGS = {"train_loss": "train/loss", "train_nll": "train/nll", "train_mmd": "train/mmd",
        "val_loss": "val/nll", "lr": "train/lr", "epoch_s": "time/epoch_s",
        "windows_per_s": "time/windows_per_s"}


def tensorboard_available() -> bool:
    return importlib.util.find_spec("tensorboardX") is not None


class EventLog:
    """Scalars of each epoch's metrics row; a no-op when disabled."""

    def __init__(self, folder: str | Path, enabled: bool | None = None):
        if enabled is None:
            enabled = tensorboard_available()
        self._writer = None
        if enabled:
            try:
                from tensorboardX import SummaryWriter
            except ImportError as e:
                raise ImportError("TensorBoard event files need tensorboardX: pip install -e "
                                  "\".[tensorboard]\" (or train without --tensorboard)") from e
            self._writer = SummaryWriter(str(folder), flush_secs=30)

    @property
    def enabled(self) -> bool:
        return self._writer is not None

    def write(self, row: dict) -> None:
        if self._writer is None:
            return
        for key, tag in TAGS.items():
            v = row.get(key)
            if v is not None:
                self._writer.add_scalar(tag, float(v), int(row["epoch"]))

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
