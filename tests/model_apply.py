"""A model applied in tests as one jitted program per (model, shape), not op by op.

Applied eagerly, a flax model compiles each of its primitives on its own for every new input
shape, and a test that applies a few models at a few shapes spent most of its time there:
``test_base_padding_invariance`` took 50 s in the suite eagerly, 6 s jitted (docs/decisions.md,
"Start-up"). ``apply(model, variables, *args, **kw)`` is ``model.apply`` with its keywords
(``train``, ``mutable``, ``return_graphs``) static.
"""
import functools

import jax


@functools.cache
def _jitted(model):
    return jax.jit(model.apply, static_argnames=("train", "mutable", "return_graphs"))


def apply(model, variables, *args, **kw):
    if isinstance(kw.get("mutable"), list):
        kw["mutable"] = tuple(kw["mutable"])  # static arguments must hash
    return _jitted(model)(variables, *args, **kw)
