"""A split: all 20-frame windows of one scene's split (or of loose files), padded.

Shapes (W windows, T = 20 frames = 8 observed + 12 predicted, N_max pedestrians):

* ``Split.pos``  ``[W, T, N_max, 2]`` positions (metres) relative to the window's origin
* ``Split.origin`` ``[W, 2]`` float64: the window's origin in the file's frame (the mean of
  its last observed positions), so ``pos + origin`` is where the file puts them (rounded to
  4 decimals); every metric is a difference of positions and ignores it
* ``Split.rel``  ``[W, T, N_max, 2]`` displacements ``pos[t] - pos[t-1]``, ``rel[:, 0] = 0``
* ``Split.mask`` ``[W, N_max]`` 1.0 for a real pedestrian, 0.0 for padding

Pedestrians of a window are ordered by ascending id and left-aligned: real ones first, so
slicing ``[..., :N_b, :]`` of a split padded to ``N_max`` gives the ``N_b``-padded window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Split:
    """All windows of one scene/split, padded to ``N_max`` pedestrians (see module docstring)."""

    name: str
    pos: np.ndarray  # [W, T, N_max, 2] float32
    rel: np.ndarray  # [W, T, N_max, 2] float32
    mask: np.ndarray  # [W, N_max] float32
    n: np.ndarray  # [W] int32 pedestrians per window
    file_index: np.ndarray  # [W] which file of the split
    start_frame: np.ndarray  # [W] first frame index inside its file
    files: tuple[str, ...]
    # The data report of the split's files (kagt_jax.data.report.split_report); None when
    # the split was built by hand.
    report: dict | None = None
    # [W, 2] float64, the windows' origins in the file's frame; None: ``pos`` is that frame
    origin: np.ndarray | None = None

    def world(self, w: int) -> np.ndarray:
        """``[T, N_w, 2]`` float64: window ``w``'s real pedestrians where the file puts them."""
        p = self.pos[w, :, :int(self.n[w])].astype(np.float64)
        return p if self.origin is None else p + self.origin[w]

    @property
    def num_windows(self) -> int:
        return int(self.n.shape[0])

    @property
    def num_peds(self) -> int:
        return int(self.n.sum())

    @property
    def max_n(self) -> int:
        return int(self.n.max())

    def subset(self, idx: np.ndarray) -> Split:
        idx = np.asarray(idx)
        nmax = int(self.n[idx].max())
        return Split(
            self.name,
            self.pos[idx, :, :nmax],
            self.rel[idx, :, :nmax],
            self.mask[idx, :nmax],
            self.n[idx],
            self.file_index[idx],
            self.start_frame[idx],
            self.files,
            self.report,
            None if self.origin is None else self.origin[idx],
        )
