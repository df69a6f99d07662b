"""Random draws that compile fast on the CPU, and the PyTorch-style initialisers built on them.

XLA's CPU compiler spends seconds on jax's threefry generator over a shape of several axes,
and a fraction of that on the same numbers drawn flat (docs/decisions.md, "Start-up", has
the measurements). jax's numbers of shape ``S`` are those of ``prod(S)``
drawn flat and reshaped (``tests/lib/test_rng.py`` checks it bit for bit for every shape the
package draws), so these functions draw flat and reshape: the same values, a fraction of
the compilation. Every first call of a model init, an evaluation or a sampler pays it, in
each new process whose compile cache does not hold the program yet.

- ``uniform(key, shape, dtype, minval, maxval)`` and ``normal(key, shape, dtype)``:
  ``jax.random``'s, scalar bounds only;
- ``torch_kernel_init``: flax's ``variance_scaling(1/3, "fan_in", "uniform")``, PyTorch's
  default for ``nn.Conv2d`` / ``nn.Linear`` weights (kaiming_uniform with ``a = sqrt(5)``:
  ``U(+-1/sqrt(fan_in))``), ``fan_in = shape[-2] * prod(shape[:-2])``;
- ``torch_bias_init(fan_in)``: PyTorch's bias default, ``U(+-1/sqrt(fan_in))``;
- ``stream(seed, name)``: the root key of one named random stream of a seed (``STREAMS``).

Named streams: every random draw of the package descends from ``jax.random.key(seed)``
through one ``fold_in`` with its stream's own constant (``STREAMS``), then through its own
indices (a step and a micro-batch; a scene, a window and a pedestrian). Roots of different
names are different keys, so no two uses share a draw: the model's initialisation, the
training loss (MMD draws, augmentation), the evaluation of each scene, the calibration on
validation, KDE-NLL's draws, the learned set's fit and the Predictor's default draw.
(``jax.random.split(k)[i]`` equals ``fold_in(k, i)`` on this jax: deriving roots by
``split`` and scenes by a small ``fold_in`` made a seed-0 model's init key ETH's evaluation
key; docs/decisions.md, "Named random streams".)
"""

from __future__ import annotations

import math
import zlib

import jax
import jax.numpy as jnp


def uniform(key, shape, dtype=jnp.float32, minval=0.0, maxval=1.0):
    """``jax.random.uniform(key, shape, dtype, minval, maxval)`` drawn flat (scalar bounds)."""
    shape = tuple(shape)
    return jax.random.uniform(key, (math.prod(shape),), dtype, minval, maxval).reshape(shape)


def normal(key, shape, dtype=jnp.float32):
    """``jax.random.normal(key, shape, dtype)`` drawn flat."""
    shape = tuple(shape)
    return jax.random.normal(key, (math.prod(shape),), dtype).reshape(shape)


def torch_kernel_init(key, shape, dtype=jnp.float32):
    """``nn.initializers.variance_scaling(1/3, "fan_in", "uniform")(key, shape, dtype)``,
    the same operations on a flat draw (features last, inputs second to last)."""
    shape = tuple(shape)
    fan_in = shape[-2] * (math.prod(shape) / shape[-2] / shape[-1])
    variance = jnp.array((1.0 / 3.0) / fan_in, dtype=dtype)
    return uniform(key, shape, dtype, -1) * jnp.sqrt(3 * variance)


def torch_bias_init(fan_in: int):
    """``init(key, shape, dtype) -> U(+-1/sqrt(fan_in))``, PyTorch's default bias."""
    bound = 1.0 / fan_in**0.5
    return lambda key, shape, dtype=jnp.float32: uniform(key, shape, dtype, -bound, bound)


# The streams a seed roots, each folded in by a constant of its own (the crc32 of its name,
# far from the small indices folded in below a root). Two draws have sub-streams of their
# own below a root: KDE-NLL's (``evaluation.evaluate.KDE_FOLD`` into a scene's key) and the
# augmentation's (``training.augment.AUGMENT_STREAM`` into a step's key).
STREAMS = {name: zlib.crc32(name.encode()) & 0x7FFFFFFF for name in (
    "init",         # model initialisation
    "loss",         # a training step's key: fold_in(root, step) (MMD draws, augmentation)
    "evaluation",   # the test-time sampling: fold_in(root, scene index), then window, pedestrian
    "calibration",  # the sampling choice on validation (tau, coherence; sampled-CV spreads)
    "set_fit",      # the learned sample set: its initialisation and shuffles
    "set_copies",   # the learned sample set: its training copies' transforms
    "predict",      # Predictor.predict's default key
    "set_finetune",  # the encoder's fine-tune with the set: its windows' transforms
    "set_scratch",  # that fine-tune from scratch: fold_in 0 the backbone's init, 1 the head's
)}
STREAMS_VERSION = 2  # recorded with results; 1: the legacy PRNGKey/split derivation


def stream(seed: int, name: str) -> jax.Array:
    """The typed root key (``jax.random.key``) of stream ``name`` of ``seed``."""
    if name not in STREAMS:
        raise KeyError(f"unknown random stream {name!r} (known: {', '.join(STREAMS)})")
    return jax.random.fold_in(jax.random.key(int(seed)), STREAMS[name])
