"""Layer 4, evaluation: metrics, baselines, evaluation, sources, prediction, plots, health.

Modules: ``metrics`` (the ``METRICS`` registry), ``baselines`` (the ``BASELINES`` registry),
``evaluate`` (best-of-K evaluation), ``programs`` (what each kind of source runs: one
dispatch), ``tables`` (its text tables), ``categories`` (TrajNet++ types), ``sources``
(what a table row evaluates), ``predict``
(``Predictor``), ``plots``, ``health`` (BatchNorm gains, the val stress test). Imports the
layers below (config, data, model, training's run folders).
"""

from kagt_jax.evaluation.evaluate import SampledCV, evaluate, evaluate_split
from kagt_jax.evaluation.health import bn_health, stress_test
from kagt_jax.evaluation.predict import Prediction, Predictor
from kagt_jax.evaluation.tables import format_tables

__all__ = ["SampledCV", "evaluate", "evaluate_split", "format_tables", "bn_health",
           "stress_test", "Prediction", "Predictor"]
