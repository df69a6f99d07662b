"""kagt-jax: KAGT (ITSC 2023) and its Social-STGCNN base in JAX/Flax.

The handful of names a user calls (imported on first use, so ``import kagt_jax`` is cheap):
``load_config``, ``Config``, ``load_split``, ``train``, ``train_sweep``, ``evaluate``,
``Predictor``. The layers, bottom to top (each imports only those below it):
``config``/``runtime`` -> ``data`` -> ``model`` -> ``training`` -> ``evaluation`` -> ``study``
-> ``cli``.
"""

_API = {
    "load_config": "kagt_jax.config", "Config": "kagt_jax.config",
    "load_split": "kagt_jax.data", "train": "kagt_jax.training.loop",
    "train_sweep": "kagt_jax.training.sweep", "evaluate": "kagt_jax.evaluation.evaluate",
    "Predictor": "kagt_jax.evaluation.predict",
}
__all__ = sorted(_API)


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'kagt_jax' has no attribute {name!r}")
