"""Packed micro-batches: several windows side by side in one padded row (``packing = "rows"``).

A bucketed micro-batch gives every window a row of its bucket's width, so a batch of small
windows is mostly padding and the last micro-batch of a bucket mostly empty filler windows
(docs/decisions.md, "Packed rows"). A packed micro-batch is ``R`` rows of ``S`` slots
(``R * S = micro_nodes``); a row holds as many windows, back to back, as fit. Shapes:

- ``PackedChunk.idx [K]``: the micro-batch's windows (split indices; ``-1``: unused),
  ``K = max(1, micro_nodes // 4)``;
- ``slot_w [R, S]``: the window of each slot, ``0 .. K-1`` into ``idx`` (``-1``: empty);
- ``slot_p [R, S]``: the slot's pedestrian within its window;
- ``ema_w [K]``: the windows' running-statistics weights (``IIDStep``).

The model keeps every graph, BatchNorm statistic and TXP-CNN neighbour inside its window
(``seg = slot_w``), so a window's loss and gradient are those it has alone in its own row.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from kagt_jax.data.split import Split

log = logging.getLogger(__name__)

class PackedChunk(NamedTuple):
    """One packed micro-batch (see the module docstring)."""

    idx: np.ndarray  # [K] int32
    slot_w: np.ndarray  # [R, S] int32
    slot_p: np.ndarray  # [R, S] int32
    ema_w: np.ndarray  # [K] float32

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(R, S, K)``: what the compiled chunk program depends on."""
        return (*self.slot_w.shape, self.idx.shape[0])


def windows_per_chunk(micro_nodes: int) -> int:
    """``K``: the most windows one packed micro-batch holds."""
    return max(1, micro_nodes // 4)


_OVERFLOWS: set[int] = set()  # the padded sizes beyond the largest bucket logged so far


def overflow_size(n: int, largest: int) -> int:
    """The padded size of a window of ``n > largest`` pedestrians, over the largest bucket or
    row width: the next power of two, so a crowded scene compiles one program per power of
    two (not one per crowd size). Logged once per size, naming the setting that avoids it."""
    size = 1 << (int(n) - 1).bit_length()
    if size not in _OVERFLOWS:
        _OVERFLOWS.add(size)
        log.warning("windows of %d to %d pedestrians are beyond the largest bucket (%d): "
                    "padded to %d, a program of their own (data.buckets / "
                    "data.eval_buckets / train.pack_widths add larger ones)",
                    max(size // 2, largest) + 1, size, largest, size)
    return size


def row_width(n: int, widths: tuple[int, ...]) -> int:
    """The narrowest row width of ``widths`` that holds a window of ``n`` (beyond all:
    ``overflow_size``)."""
    for w in sorted(widths):
        if n <= w:
            return int(w)
    return overflow_size(n, max(widths))


def pack_windows(sizes, weights, ids, widths: tuple[int, ...], micro_nodes: int) -> list:
    """Best-fit decreasing: ``PackedChunk`` s that hold windows ``ids`` (``sizes[i]``
    pedestrians, running-statistics weight ``weights[i]``).

    Windows are placed largest first, each in the open row with the least room that still
    holds it (a micro-batch holds at most ``K`` windows); when none does, a new micro-batch
    of ``R = max(1, micro_nodes // S)`` rows of the narrowest width ``S`` that holds the
    window is opened. The chunks come sorted by shape (``PackedChunk.shape``), the order the
    update runs them in. Deterministic in its inputs.
    """
    sizes = np.asarray(sizes)
    k_max = windows_per_chunk(micro_nodes)
    chunks = []  # [width, rows_used [R] (next free slot), members [(i, row, start)]]
    rows = []  # [free, chunk, row]
    for i in np.argsort(-sizes, kind="stable"):
        n = int(sizes[i])
        best = None
        for r in rows:
            if n <= r[0] and len(chunks[r[1]][2]) < k_max and (best is None or r[0] < best[0]):
                best = r
        if best is None:
            s = row_width(n, widths)
            nr = max(1, micro_nodes // s)
            chunks.append([s, [0] * nr, []])
            for j in range(nr):
                rows.append([s, len(chunks) - 1, j])
            best = rows[-nr]
        c = chunks[best[1]]
        c[2].append((int(i), best[2], c[1][best[2]]))
        c[1][best[2]] += n
        best[0] -= n
    out = []
    for s, used, members in chunks:
        nr = len(used)
        slot_w = np.full((nr, s), -1, np.int32)
        slot_p = np.zeros((nr, s), np.int32)
        idx = np.full(k_max, -1, np.int32)
        ema = np.zeros(k_max, np.float32)
        for k, (i, row, start) in enumerate(members):
            n = int(sizes[i])
            slot_w[row, start:start + n] = k
            slot_p[row, start:start + n] = np.arange(n)
            idx[k] = ids[i]
            ema[k] = weights[i]
        out.append(PackedChunk(idx, slot_w, slot_p, ema))
    return sorted(out, key=lambda c: c.shape)  # stable: the order the update call runs them


def packing_share(split: Split, chunks) -> dict:
    """Slots of packed micro-batches: the share that holds a real pedestrian."""
    slots = sum(c.slot_w.size for c in chunks)
    real = sum(int(split.n[c.idx[c.idx >= 0]].sum()) for c in chunks)
    return {"micro_batches": len(chunks), "slots": slots, "real": real / max(slots, 1)}
