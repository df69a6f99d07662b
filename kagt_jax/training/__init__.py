"""Layer 3, training: augmentation, step factories, the loop, run folders, sweeps, the queue.

Modules: ``augment``, ``steps`` (state, pure step factories, ``Compiled``), ``variables``
(flat npz of a model's variables), ``rundir`` (run folders and orbax checkpoints), ``loop``
(``train``, resume, the one epoch loop; ``setup``), ``sweep`` (vmapped alpha/seed sweeps),
``queue`` (``RunSpec``, ``run_queue``: many runs as processes), ``backends`` (``BACKENDS``:
where those processes run, this machine or a Ray cluster). Imports ``kagt_jax.data``,
``kagt_jax.model`` and ``kagt_jax.config``.
"""

from kagt_jax.training.backends import BACKENDS
from kagt_jax.training.loop import TrainingDiverged, train
from kagt_jax.training.queue import RunSpec, run_queue
from kagt_jax.training.rundir import CheckpointError, RunDir, load_run_variables
from kagt_jax.training.sweep import train_sweep

__all__ = ["BACKENDS", "TrainingDiverged", "train", "RunSpec", "run_queue", "CheckpointError",
           "RunDir", "load_run_variables", "train_sweep"]
