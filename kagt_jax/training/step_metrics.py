"""What one training update reports: ``StepMetrics`` (shared by the step factories)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class StepMetrics(NamedTuple):
    """What one update reports, by name (each a scalar; ``[steps, ...]`` once an epoch's
    are stacked, ``[..., members]`` in a sweep): the loss minimised, its NLL term and its MMD
    term (NaN where the program leaves the MMD out)."""

    loss: jax.Array
    nll: jax.Array
    mmd: jax.Array


def stack_metrics(metrics: list[StepMetrics]) -> StepMetrics:
    """An epoch's per-update ``StepMetrics`` as one with a leading ``[steps]`` axis."""
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *metrics)
