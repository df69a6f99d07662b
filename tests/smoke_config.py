"""The test suite's small training shapes, read from ``configs/smoke.toml``.

Every small training run in the suite (batches of 64, 192 training windows, buckets
(16, 64)) uses these shapes, so that one compilation of each program serves them all
(docs/decisions.md, "The test suite on two cores"). Tests override only what they test
(epochs, variant, alpha, ...), never the shapes: ``SMOKE.replace(train={"epochs": 3})``.
The golden-numerics test keeps its own literal shapes (they are what its file records) and
checks that they are still these.
"""
from pathlib import Path

from kagt_jax.config import load_config

SMOKE_TOML = Path(__file__).resolve().parent.parent / "configs" / "smoke.toml"
# A Config on ETH (the scene the suite trains on) with smoke.toml's shapes and 2 epochs.
SMOKE = load_config(SMOKE_TOML).replace(scene="eth")
