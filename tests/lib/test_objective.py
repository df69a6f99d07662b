"""One model, one loss, flax's train state (issue 50, item 8): ``model_of`` builds the model,
``TrainState.create`` the state, ``state.apply_fn`` runs it, ``objective`` is the loss of a
step and of an ``iid`` micro-batch alike, and the learning rate is read from the schedule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.data import load_split
from kagt_jax.model.losses import nll_loss, total_loss
from kagt_jax.model.network import TrajectoryModel, forward, model_of
from kagt_jax.training.objective import objective, window_nll_sum
from kagt_jax.training.steps import (
    DeviceSplit,
    gather,
    init_state,
    lr_at_epoch,
    lr_schedule,
    to_device,
)

from smoke_config import SMOKE


def test_model_of_a_config_and_of_a_model_config_agree():
    cfg = SMOKE.replace(data={"pred_len": 8})
    m = model_of(cfg)
    assert isinstance(m, TrajectoryModel) and m.pred_len == 8 and m.cfg == cfg.model
    assert model_of(cfg.model, 8) == m
    assert model_of(cfg.model).pred_len == 12


def test_the_state_is_flax_s_create_with_an_int32_step():
    st = init_state(SMOKE, 10)
    assert st.step.dtype == jnp.int32 and st.step.shape == ()
    assert st.opt_state is not None and set(st.variables) == {"params", "batch_stats"}
    # apply_fn is the model's apply: the same outputs as model_of(cfg).apply
    x = jnp.zeros((1, 20, 3, 2))
    mask = jnp.ones((1, 3))
    a = forward(st.apply_fn, st.variables, x, x, mask, 8)
    b = forward(model_of(SMOKE).apply, st.variables, x, x, mask, 8)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("decay_epoch", [0, 3])
def test_the_learning_rate_is_read_from_the_schedule(decay_epoch):
    cfg = SMOKE.replace(train={"lr": 0.01, "lr_decay": 0.2, "lr_decay_epoch": decay_epoch})
    steps = 7
    sched = lr_schedule(cfg, steps)
    for epoch in range(6):
        want = 0.01 if epoch < decay_epoch else 0.002
        assert lr_at_epoch(cfg, epoch) == want
        # every update of the epoch gets that rate, to float32
        for s in (epoch * steps, epoch * steps + steps - 1):
            assert float(sched(s)) == pytest.approx(want, rel=1e-6)


def test_the_summed_objective_is_the_mean_one_times_the_real_windows():
    """``reduce="sum"`` (a micro-batch) over ``real`` windows is ``real`` times
    ``reduce="mean"`` (a whole step) on the same windows, and the mean is
    ``losses.total_loss`` of the same forward pass; validation's sum is the NLL part."""
    split = load_split("eth", "val")
    d: DeviceSplit = to_device(split, SMOKE.data.buckets)
    idx = jnp.array([0, 1, 2, -1])  # three real windows and a filler
    pos, rel, mask, _ = gather(d, idx, 16)
    st = init_state(SMOKE, 10)
    key = jax.random.key(3)
    alpha = jnp.float32(0.3)
    t = SMOKE.train
    mean, (_, nll_m, mmd_m) = objective(st.apply_fn, st.params, st.batch_stats, pos, rel, mask,
                                        8, key, alpha, t)
    total, (_, nll_s, mmd_s) = objective(st.apply_fn, st.params, st.batch_stats, pos, rel,
                                         mask, 8, key, alpha, t, reduce="sum", real=3.0)
    np.testing.assert_allclose(total, 3.0 * mean, rtol=1e-5)
    np.testing.assert_allclose([nll_s, mmd_s], [3.0 * nll_m, 3.0 * mmd_m], rtol=1e-5)
    out, _ = forward(st.apply_fn, st.variables, pos, rel, mask, 8, train=True,
                     mutable=["batch_stats"])
    want, (nll, mm) = total_loss(key, out, rel[:, 8:], mask, alpha, t.mmd_max, t.mmd_form)
    assert float(mean) == float(want) and float(nll_m) == float(nll)
    no_mmd, (_, _, nan) = objective(st.apply_fn, st.params, st.batch_stats, pos, rel, mask, 8,
                                    key, alpha, t, mmd=False)
    assert float(no_mmd) == float(nll) and np.isnan(nan)
    ev = forward(st.apply_fn, st.variables, pos, rel, mask, 8)
    assert float(window_nll_sum(ev, rel[:, 8:], mask)) == pytest.approx(
        3.0 * float(nll_loss(ev, rel[:, 8:], mask)), rel=1e-6)  # the filler counts 0
    with pytest.raises(ValueError, match="reduce"):
        objective(st.apply_fn, st.params, st.batch_stats, pos, rel, mask, 8, key, alpha, t,
                  reduce="max")
