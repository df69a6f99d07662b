"""What a run's checkpoints are to orbax: how they are ranked and which are kept
(``rank``, ``preservation_policy``), the template a restore is given (``state_template``,
``abstract``: ``jax.ShapeDtypeStruct`` leaves, no initialisation computed) and the check that
a stored checkpoint fits that template before orbax reads it (``check_fits``). Used by
``rundir.RunDir``; no run folder here."""

from __future__ import annotations

import jax
import numpy as np
import orbax.checkpoint as ocp

from kagt_jax import errors
from kagt_jax.config import Config
from kagt_jax.training.steps import init_state


class CheckpointError(errors.UserError):
    """A checkpoint that is missing, damaged or does not fit the model; names the checkpoint."""


def rank(metrics: dict) -> tuple:
    """The order orbax ranks checkpoints by (``best_mode="min"``): the validation loss, the
    earlier epoch first among equals (the training loop's rule: only a strictly better
    epoch is a new best)."""
    return (metrics["val_loss"], metrics["epoch"])


def preservation_policy():
    """What the manager keeps: the two newest checkpoints and the two best by validation
    loss. Two of each because orbax prunes right after a save completes, before its
    checksum is written (which is what commits it): should the process die in between, the
    newest *committed* checkpoint and the best one up to it are still there
    (docs/decisions.md, "Checkpoints the way orbax documents them")."""
    pp = ocp.checkpoint_managers
    return pp.AnyPreservationPolicy([
        pp.LatestN(n=2),
        pp.BestN(get_metric_fn=rank, reverse=True, n=2, keep_checkpoints_without_metrics=False),
    ])


def state_template(cfg: Config, steps_per_epoch: int = 1):
    """The train state's structure as ``jax.ShapeDtypeStruct``s (``jax.eval_shape``: no
    initialisation is computed), the template a restore needs."""
    return jax.eval_shape(lambda: init_state(cfg, steps_per_epoch))


def abstract(like):
    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    return jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype, sharding=dev), like)


def first_line(e: Exception) -> str:
    """How a checkpoint error quotes orbax: its first line, at most 300 characters."""
    return errors.first_line(e, limit=300)


def check_fits(name, stored, like) -> None:
    """Compare a checkpoint's stored array shapes (orbax's item metadata) with ``like``
    before restoring: a model config that does not match its checkpoint is a clear error
    (orbax's own failure leaves tracebacks from its background threads)."""
    key = lambda k: str(getattr(k, "key", getattr(k, "idx", getattr(k, "name", k))))
    have = {tuple(key(k) for k in path): tuple(getattr(leaf, "shape", None) or ())
            for path, leaf in jax.tree_util.tree_leaves_with_path(stored)}
    want = {tuple(key(k) for k in path): tuple(np.shape(leaf))
            for path, leaf in jax.tree_util.tree_leaves_with_path(like)}
    missing = sorted(set(want) - set(have))
    if missing:
        raise CheckpointError(f"checkpoint {name} does not match the run's model config: "
                              f"it has no {'/'.join(missing[0])} (config.json changed?)")
    for k, shape in want.items():
        if have[k] != shape:
            raise CheckpointError(
                f"checkpoint {name} does not match the run's model config: {'/'.join(k)} "
                f"is {list(have[k])} in the checkpoint, {list(shape)} for the config "
                "(config.json changed?)")
