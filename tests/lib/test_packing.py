"""Packed rows (``train.packing = "rows"``): the layout, and that packing changes no window's
loss, gradient or statistics beyond float32 rounding."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import Config, config_from_json
from kagt_jax.data.packing import pack_windows, packing_share, windows_per_chunk
from kagt_jax.model.network import PedConv, TrajectoryModel, forward
from kagt_jax.training.loop import epoch_plan, init_state, seed_keys, setup
from kagt_jax.training.packed import gather_packed
from kagt_jax.training.steps import gather

from smoke_config import SMOKE


def test_pack_windows_places_every_window_once_contiguously():
    rng = np.random.default_rng(0)
    sizes = rng.integers(2, 58, 128)
    ids = rng.permutation(1000)[:128]
    w = rng.random(128).astype(np.float32)
    chunks = pack_windows(sizes, w, ids, (16, 24, 32, 64), 256)
    seen = []
    for c in chunks:
        r, s, k = c.shape
        assert k == windows_per_chunk(256) and r * s <= 256
        for j in np.flatnonzero(c.idx >= 0):
            i = int(np.flatnonzero(ids == c.idx[j])[0])
            rows, cols = np.nonzero(c.slot_w == j)
            assert len(set(rows)) == 1, "a window spans one row"
            assert list(cols) == list(range(cols[0], cols[0] + sizes[i])), "contiguous"
            assert list(c.slot_p[rows, cols]) == list(range(sizes[i]))
            assert c.ema_w[j] == w[i]
            seen.append(int(c.idx[j]))
        assert not (c.ema_w[c.idx < 0]).any()
    assert sorted(seen) == sorted(ids.tolist())
    assert [c.shape for c in chunks] == sorted(c.shape for c in chunks)
    again = pack_windows(sizes, w, ids, (16, 24, 32, 64), 256)
    assert all(all((a == b).all() for a, b in zip(x, y, strict=True))
               for x, y in zip(chunks, again, strict=True))


def test_packed_rows_waste_fewer_slots_than_buckets():
    s = setup(SMOKE.replace(train={"packing": "rows"}))
    packed = [c for st in epoch_plan(s.train, s.cfg, 0) for c in st.chunks]
    bucketed = [c for st in epoch_plan(s.train, s.cfg.replace(train={"packing": "buckets"}), 0)
                for c in st.chunks]
    slots = sum(len(i) * n for i, n, _ in bucketed)
    real = sum(int(s.train.n[i[i >= 0]].sum()) for i, _, _ in bucketed)
    assert packing_share(s.train, packed)["real"] > real / slots + 0.1


@pytest.mark.parametrize("variant", ["base", "st_graph"])
def test_packed_forward_is_each_window_alone(variant):
    """Training-mode outputs and BatchNorm contributions of a packed micro-batch against
    each of its windows alone in its own row (the model's distance term included)."""
    cfg = SMOKE.replace(model={"variant": variant},
                        train={"packing": "rows", "pack_widths": (16, 32, 64)})
    s = setup(cfg)
    st = init_state(cfg, s.steps)
    model = TrajectoryModel(cfg.model, cfg.data.pred_len)
    c = max((c for step in epoch_plan(s.train, cfg, 0) for c in step.chunks),
            key=lambda c: int((c.idx >= 0).sum()))
    cj = type(c)(*map(jnp.asarray, c))
    pos, rel, mask, seg = gather_packed(s.dtrain, cj)
    out, upd = jax.jit(lambda *a: forward(model.apply, st.variables, *a, 8, train=True,
                                          mutable=["batch_stats"], bn_weights=cj.ema_w,
                                          seg=seg))(pos, rel, mask)
    want_stats = None
    assert (c.idx >= 0).sum() > c.shape[0], "some row holds several windows"

    @jax.jit  # one compiled program for every window (eager, the loop took most of the test)
    def alone(i, w):
        b = gather(s.dtrain, i, 64)
        return forward(model.apply, st.variables, b.pos, b.rel, b.mask, 8, train=True,
                       mutable=["batch_stats"], bn_weights=w)

    for k in np.flatnonzero(c.idx >= 0):
        rows, cols = np.nonzero(c.slot_w == k)
        o1, u1 = alone(jnp.asarray([c.idx[k]]), jnp.asarray([c.ema_w[k]]))
        np.testing.assert_allclose(np.asarray(out)[rows[0]][:, cols],
                                   np.asarray(o1)[0][:, :len(cols)], atol=2e-5)
        want_stats = u1 if want_stats is None else jax.tree_util.tree_map(jnp.add, want_stats,
                                                                          u1)
    for a, b in zip(jax.tree_util.tree_leaves(upd), jax.tree_util.tree_leaves(want_stats),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("variant", ["base", "st_graph"])
def test_packed_update_is_the_bucketed_update(variant):
    """One ``iid`` update, packed and bucketed (NLL only: the MMD's draws depend on which
    windows share a micro-batch): the same loss, parameters and running statistics."""
    got = {}
    for packing in ("buckets", "rows"):
        cfg = SMOKE.replace(model={"variant": variant},
                            train={"alpha": 0.0, "packing": packing})  # smoke: rows of 64
        s = setup(cfg)
        plan = epoch_plan(s.train, cfg, 0)
        got[packing] = s.programs.iid_step(init_state(cfg, s.steps), s.dtrain, plan[0],
                                           jnp.float32(0.0), seed_keys(0)[1])
    (a, ma), (b, mb) = got["buckets"], got["rows"]
    np.testing.assert_allclose(float(ma.loss), float(mb.loss), rtol=1e-6)
    # Compared over the whole update, not leaf by leaf: slots whose input is exactly zero (the
    # first frame's displacement) sit on PReLU's kink after a BatchNorm whose mean is zero up to
    # rounding, so the slope taken there, and one bias element's gradient, can follow the
    # rounding (measured: window 39 of the smoke split, tcn_bn1 bias, 1% of that leaf's step).
    init = init_state(SMOKE.replace(model={"variant": variant}), 1)
    def leaves(tree):
        return np.concatenate([np.ravel(np.asarray(v)) for v in jax.tree_util.tree_leaves(tree)])

    pa, pb, p0 = leaves(a.params), leaves(b.params), leaves(init.params)
    rel = np.linalg.norm(pa - pb) / np.linalg.norm(pa - p0)
    assert rel < 1e-3, rel
    for x, y in zip(jax.tree_util.tree_leaves(a.batch_stats),
                    jax.tree_util.tree_leaves(b.batch_stats), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("form", ["conv", "matmul"])
def test_ped_conv_is_flax_conv_and_respects_windows(form):
    x = jax.random.normal(jax.random.PRNGKey(0), (2, 5, 9, 8))
    conv = PedConv(12, 72, form)
    v = conv.init(jax.random.PRNGKey(1), x)
    ref = nn.Conv(12, (3, 3), padding=1)
    np.testing.assert_allclose(np.asarray(conv.apply(v, x)), np.asarray(ref.apply(v, x)),
                               atol=1e-6)
    seg = jnp.asarray([[0, 0, 0, 1, 1, 2, 2, 2, 2]] * 2)
    y = np.asarray(conv.apply(v, x, seg))
    for lo, hi in ((0, 3), (3, 5), (5, 9)):  # each window alone, zero padded
        np.testing.assert_allclose(y[:, :, lo:hi], np.asarray(ref.apply(v, x[:, :, lo:hi])),
                                   atol=1e-6)


def test_configs_from_before_packing_are_refused_until_migrated():
    """A run config from before packed rows trained bucketed; it is not read with today's
    default ("rows") but refused with the migration command (scripts/migrate_runs.py, tested
    in tests/lib/test_readings.py), and a migrated one says "buckets"."""
    from kagt_jax.errors import UserError

    old = Config().to_dict()
    del old["train"]["packing"], old["train"]["pack_widths"]
    with pytest.raises(UserError, match="no train.packing.*migrate_runs.py"):
        config_from_json(old)
    old["train"]["packing"] = "buckets"  # what the migration writes
    assert config_from_json(old).train.packing == "buckets"
    assert Config().train.packing == "rows"
    with pytest.raises(ValueError, match="pack_widths"):
        from kagt_jax.config import validate
        validate(Config().replace(train={"pack_widths": (64, 32)}))


def test_packed_update_on_two_devices_is_the_one_device_update():
    """``train(devices=2)``, what ``bin/train.py`` does on two cores: an update's packed
    micro-batches dealt to two CPU devices (conftest exposes two) give the one-device update
    up to float32 rounding, the MMD term included (its draws follow the micro-batch's index,
    not its device)."""
    if len(jax.local_devices()) < 2:
        pytest.skip("needs XLA_FLAGS=--xla_force_host_platform_device_count=2 (conftest)")
    cfg = SMOKE.replace(model={"variant": "base"}, train={"alpha": 0.3})
    s = setup(cfg, devices=2)
    assert len(s.devices) == 2
    plan = epoch_plan(s.train, cfg, 0)
    assert len(plan[0].chunks) >= 2  # something to deal
    copy = lambda t: jax.tree_util.tree_map(jnp.array, t)
    st = init_state(cfg, s.steps)
    # One StepPrograms for both, and the reference's split placed on device 0 (s.dtrain):
    # the one-device call and device 0's share are then one program, compiled once.
    assert s.dtrain.pos.committed
    a, ma = s.programs.iid_step(copy(st), s.dtrain, plan[0], jnp.float32(0.3), seed_keys(0)[1])
    b, mb = s.programs.iid_step(copy(st), s.dtrain_all, plan[0], jnp.float32(0.3),
                                seed_keys(0)[1])
    np.testing.assert_allclose(np.asarray(ma), np.asarray(mb), rtol=1e-5)  # loss, nll, mmd
    assert np.isfinite(float(ma.mmd)) and float(ma.mmd) != 0.0
    init = init_state(cfg, 1)
    moved = 0
    for col in ("params", "batch_stats"):
        for x, y, x0 in zip(*(jax.tree_util.tree_leaves(getattr(t, col)) for t in (a, b, init)),
                            strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=2e-6)
            moved += int(np.any(np.asarray(x) != np.asarray(x0)))
    assert moved > 10  # the update did move the state
