"""``kagt_jax.model.rng``: flat draws reshaped are jax.random's numbers, bit for bit, and the
initialisers are flax's ``variance_scaling(1/3, "fan_in", "uniform")`` and PyTorch's bias.

Small shapes of every rank the package draws (1 to 5 axes): the property is the generator's,
not the size's, and jax.random over several axes is what compiles slowly."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.model import rng

SHAPES = [(5,), (2, 5), (3, 2, 4), (3, 1, 2, 3), (3, 3, 2, 2), (2, 2, 3, 2, 2)]


@pytest.mark.parametrize("shape", SHAPES, ids=str)
def test_flat_draws_are_jax_randoms(shape):
    key = jax.random.PRNGKey(11)
    np.testing.assert_array_equal(rng.uniform(key, shape, jnp.float32, -0.3, 0.7),
                                  jax.random.uniform(key, shape, jnp.float32, -0.3, 0.7))
    np.testing.assert_array_equal(rng.normal(key, shape), jax.random.normal(key, shape))
    if len(shape) >= 2:
        flax_init = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")
        np.testing.assert_array_equal(rng.torch_kernel_init(key, shape), flax_init(key, shape))
    b = 1.0 / 7**0.5
    np.testing.assert_array_equal(rng.torch_bias_init(7)(key, shape),
                                  jax.random.uniform(key, shape, jnp.float32, -b, b))

