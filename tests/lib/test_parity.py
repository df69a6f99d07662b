"""Training parity with the reference code: four SGD steps of ``reference_train_steps.npz``.

The fixture (see ``shared/reference/social_stgcnn/README.md``) holds the initial state of the
reference model, the first 512 windows of ``crowds_zara02_train.txt``, and, for each of four
steps of 128 windows (mean loss, lr 0.01, plain SGD), the loss, the per-window NLL, every
gradient and the state after the step. The project's own training step, started from the
reference's state before each step and fed the same windows in the same order, must land on
all of them up to float32 rounding (``tests/parity_steps.py``: one step at a time, so the
rounding of one step is not amplified by the next).

The tolerances bound the difference between PyTorch's float32 and ours, and hold on any x86-64
CPU: ``python scripts/isa_spread.py`` measured every quantity under four instruction sets
(AVX2, AVX, SSE4.2 and the machine's own; ``results/isa_spread.json``; docs/decisions.md,
"Tests on any CPU"), and each bound lies above the largest difference seen by at least five
times the spread between the instruction sets (most quantities do not move at all between
them: one step from the same state is nearly deterministic; chaining four steps is not).
The ill-conditioned first BatchNorm bias (``SOFT``) has looser bounds of its own.
"""

from pathlib import Path

import numpy as np
import pytest
from parity_steps import FIXTURE, SOFT, load_fixture, steps

# name: bound (see the module docstring for where they come from)
TOL = {"window_nll": 2e-5, "loss": 2e-6, "grad": 2e-4, "soft_grad": 5e-3,
       "after": 5e-5, "soft_after": 1e-4, "eval_nll": 5e-5}

pytestmark = pytest.mark.skipif(not Path(FIXTURE).is_file(), reason=f"no {FIXTURE}")


def test_four_reference_sgd_steps():
    arrays, data = load_fixture()
    for s, ours, ref in steps(arrays, data):
        np.testing.assert_allclose(ours["window_nll"], ref["window_nll"], atol=TOL["window_nll"],
                                   rtol=0, err_msg=f"step {s}: per-window NLL")
        assert abs(ours["loss"] - ref["loss"]) < TOL["loss"], f"step {s}: loss"
        for k, x in ours["grad"].items():
            tol = TOL["soft_grad"] if k == SOFT else TOL["grad"]
            np.testing.assert_allclose(x, ref["grad"][k], atol=tol, rtol=0,
                                       err_msg=f"step {s}: grad {k}")
        for k, x in ours["after"].items():
            tol = TOL["soft_after"] if k == "params" + SOFT else TOL["after"]
            np.testing.assert_allclose(x, ref["after"][k], atol=tol, rtol=0,
                                       err_msg=f"step {s}: {k} after the step")
        if "eval_nll" in ours:  # eval mode, the running statistics of all four steps
            np.testing.assert_allclose(ours["eval_nll"], ref["eval_nll"], atol=TOL["eval_nll"],
                                       rtol=0)
