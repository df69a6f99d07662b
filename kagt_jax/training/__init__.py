"""Layer 3, training: augmentation, step factories, the loop, run folders, sweeps, the queue.

Modules: ``augment``, ``steps`` (state, pure step factories, ``StepPrograms``), ``variables``
(flat npz of a model's variables), ``rundir`` (run folders and orbax checkpoints), ``resume``
(opening a run folder: a fresh start or a repaired resume), ``loop`` (``train``, the one
epoch loop; ``setup``), ``sweep`` (vmapped alpha/seed sweeps),
``queue`` (``RunSpec``, ``run_queue``: many runs as processes), ``backends`` (``BACKENDS``:
where those processes run, this machine or a Ray cluster). Imports ``kagt_jax.data``,
``kagt_jax.model`` and ``kagt_jax.config``.
"""

# Imported on first use, so that ``kagt_jax.training.backends`` (the CLIs' --backend
# choices) and ``kagt_jax.training.queue`` load without JAX.
_API = {
    "BACKENDS": "backends", "TrainingDiverged": "loop", "train": "loop", "RunSpec": "queue",
    "run_queue": "queue", "CheckpointError": "rundir", "RunDir": "rundir",
    "load_run_variables": "rundir", "train_sweep": "sweep",
}
__all__ = list(_API)


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f"kagt_jax.training.{_API[name]}"), name)
    raise AttributeError(f"module 'kagt_jax.training' has no attribute {name!r}")
