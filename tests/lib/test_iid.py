"""The reference's batch composition at bucketed cost (``batching = "iid"``), recomputed
BatchNorm statistics, and the U(0, 1) BatchNorm scale init."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import Config, ModelConfig
from kagt_jax.data import iid_plan, load_split, make_batch, train_plan
from kagt_jax.model.network import TrajectoryModel, init_variables
from kagt_jax.training.loop import (
    RunDir,
    StepPrograms,
    init_state,
    to_device,
    train,
)

from smoke_config import SMOKE

BUCKETS = (4, 8, 12, 16, 24, 32, 48, 64)


@pytest.fixture(scope="module")
def hotel():
    return load_split("hotel", "train")


def test_iid_plan_is_the_mixed_composition_packed_by_size(hotel):
    plan = iid_plan(hotel, 128, BUCKETS, seed=3, epoch=5, micro_nodes=256)
    mixed = train_plan(hotel, 128, BUCKETS, 3, 5, "mixed")
    assert len(plan) == len(mixed)
    seen = []
    for step, (idx, _) in zip(plan, mixed, strict=True):
        ids = np.concatenate([c[0] for c in step.chunks])
        real = ids[ids >= 0]
        assert sorted(real) == sorted(idx[idx >= 0])  # the same windows as the random batch
        assert step.n_real == len(real)
        seen.extend(real)
        for cidx, n_pad, w in step.chunks:
            assert len(cidx) == max(1, 256 // n_pad)  # one shape per bucket
            assert hotel.n[cidx[cidx >= 0]].max() <= n_pad
            assert np.all(w[cidx < 0] == 0)
    assert sorted(seen) == list(range(hotel.num_windows))


def test_iid_ema_weights_are_the_sequential_update(hotel):
    """keep * r + sum w_i s_i equals updating r window by window in the batch's order."""
    step = iid_plan(hotel, 128, BUCKETS, 0, 0, 256)[0]
    mixed = train_plan(hotel, 128, BUCKETS, 0, 0, "mixed")[0][0]
    stats = {int(i): float(i % 7) for i in mixed}  # any per-window statistic
    r = 2.0
    for i in mixed:
        r = 0.9 * r + 0.1 * stats[int(i)]
    got = step.keep * 2.0 + sum(float(w) * stats[int(i)] for c in step.chunks
                                for i, w in zip(c[0], c[2], strict=True) if i >= 0)
    assert got == pytest.approx(r, rel=1e-6)


@pytest.mark.parametrize("variant", ["base", "st_graph"])
def test_iid_step_equals_the_padded_batch_step(hotel, variant):
    cfg = Config(scene="hotel").replace(model={"variant": variant},
                                        train={"alpha": 0.0, "batching": "iid"})
    comp = StepPrograms(cfg)
    # Two bucket sizes (two micro-batch shapes, so two compilations instead of eight): the
    # packing across shapes is what is compared, and a full batch of smoke.toml's 64 windows
    # spans both (its micro-batch shapes are the suite's small runs', compiled once).
    buckets = (16, 64)
    d = to_device(hotel, buckets)
    root = jax.random.PRNGKey(1)
    step = iid_plan(hotel, 64, buckets, 0, 0, 256)[0]
    assert len({c[1] for c in step.chunks}) == 2 and step.n_real == 64
    batch = train_plan(hotel, 64, buckets, 0, 0, "mixed")[0][0]
    copy = lambda t: jax.tree_util.tree_map(jnp.array, t)
    st = init_state(cfg, 100)
    a, ma = comp.iid_step(copy(st), d, step, jnp.float32(0), root)
    b, mb = comp.step(copy(st), d, jnp.asarray(batch, jnp.int32), jnp.float32(0), root, 64)
    np.testing.assert_allclose([ma.loss, ma.nll], [mb.loss, mb.nll], rtol=1e-5)
    for col in ("params", "batch_stats"):
        for x, y in zip(jax.tree_util.tree_leaves(getattr(a, col)),
                        jax.tree_util.tree_leaves(getattr(b, col)), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-6)


def test_population_stats_are_the_average_of_per_window_stats(hotel):
    cfg = Config(scene="hotel").replace(model={"variant": "base", "bn_scale_init": "uniform"})
    comp = StepPrograms(cfg)
    st = init_state(cfg, 10)
    v = st.variables
    d = to_device(hotel, BUCKETS)
    idx = np.array([0, 5, 17, 300, 1200, -1])
    got = comp.population_stats(v, d, [(idx[:3], 16), (idx[3:], 64)])
    one = TrajectoryModel(cfg.model.__class__(**{**cfg.model.__dict__, "bn_momentum": 1.0}))
    per = []
    for i in idx[idx >= 0]:
        b = make_batch(hotel, [i], 64)
        _, u = one.apply(v, b.rel[:, :8], b.mask, train=True, mutable=["batch_stats"],
                         obs_pos=b.pos[:, :8])
        per.append(u["batch_stats"])
    want = jax.tree_util.tree_map(lambda *x: np.mean(np.stack(x), 0), *per)
    for x, y in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want),
                    strict=True):
        np.testing.assert_allclose(np.asarray(x), y, rtol=1e-5, atol=1e-7)


def test_bn_scale_init():
    ones = init_variables(TrajectoryModel(ModelConfig(variant="base", bn_scale_init="ones")),
                          jax.random.PRNGKey(0))
    uni = init_variables(TrajectoryModel(ModelConfig(variant="base", bn_scale_init="uniform")),
                         jax.random.PRNGKey(0))
    for name in ("tcn_bn1", "tcn_bn2", "res_bn"):
        np.testing.assert_array_equal(ones["params"][name]["scale"], 1.0)
        s = np.asarray(uni["params"][name]["scale"])
        assert np.all((s >= 0) & (s < 1)) and len(set(s.tolist())) == 5
        np.testing.assert_array_equal(uni["params"][name]["bias"], 0.0)


# The programs of tests/repro/test_results.py's recompute run (base, alpha 0, 32 windows for the
# statistics; smoke.toml's shapes): one compilation serves both files (the scale init and
# the epoch count change no program).
SMALL = SMOKE.replace(
    model={"variant": "base", "bn_scale_init": "uniform"},
    train={"batching": "iid", "alpha": 0.0, "also_recompute": True, "bn_eval_windows": 32},
)


def test_iid_resume_equals_uninterrupted_and_logs_recomputed_val(tmp_path):
    a = train(SMALL, tmp_path / "a", progress=False)
    train(SMALL, tmp_path / "b", progress=False, stop_after=1)
    b = train(SMALL, tmp_path / "b", resume=True, progress=False)
    for x, y in zip(jax.tree_util.tree_leaves(a["state"]), jax.tree_util.tree_leaves(b["state"]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    hist = RunDir(tmp_path / "b").read_history()
    assert len(hist) == 2 and all(np.isfinite(h["val_loss_recompute"]) for h in hist)
    assert (tmp_path / "b" / "best_recompute.npz").is_file()


def test_bn_eval_recompute_validates_with_the_recomputed_stats(tmp_path):
    cfg = SMALL.replace(train={"bn_eval": "recompute", "also_recompute": False, "epochs": 1})
    r = train(cfg, tmp_path / "r", progress=False)
    # The saved statistics are the average over the fixed windows, not a running average:
    # validating with them again gives the logged validation NLL.
    from kagt_jax.training.loop import bn_eval_plan, load_data, validate

    tr, va = load_data(cfg)
    comp = StepPrograms(cfg)
    st = r["state"]
    v = st.variables
    re = comp.population_stats(v, to_device(tr, cfg.data.buckets), bn_eval_plan(tr, cfg))
    for x, y in zip(jax.tree_util.tree_leaves(re), jax.tree_util.tree_leaves(st.batch_stats),
                    strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6)
    val = float(validate(comp, v, va, to_device(va, cfg.data.buckets), cfg))
    assert val == pytest.approx(r["history"][0]["val_loss"], abs=1e-5)


def test_data_parallel_iid_step_equals_one_device(hotel):
    """Micro-batches dealt to two CPU devices (conftest exposes two) give the one-device
    update up to float32 rounding, BatchNorm statistics included."""
    from kagt_jax.training.loop import replicate

    devs = jax.local_devices()
    if len(devs) < 2:
        pytest.skip("needs XLA_FLAGS=--xla_force_host_platform_device_count=2 (conftest)")
    cfg = Config(scene="hotel").replace(model={"variant": "base"},
                                        train={"alpha": 0.3, "batching": "iid"})
    comp = StepPrograms(cfg)
    root = jax.random.PRNGKey(1)
    # Micro-batches of one shape (one compilation per device), from the first batches.
    from kagt_jax.data import IIDStep

    chunks = [c for st_ in iid_plan(hotel, 128, BUCKETS, 0, 0, 256)[:4] for c in st_.chunks
              if c[1] == 8][:4]
    assert len(chunks) == 4
    n_real = sum(int((c[0] >= 0).sum()) for c in chunks)
    step = IIDStep(chunks, 0.9**n_real, n_real)
    copy = lambda t: jax.tree_util.tree_map(jnp.array, t)
    st = init_state(cfg, 100)
    # The one-device reference on a split placed on device 0: its programs are device 0's
    # share of the two-device step (compiled once for both).
    a, ma = comp.iid_step(copy(st), to_device(hotel, BUCKETS, devs[0]), step, jnp.float32(0.3),
                          root)
    b, mb = comp.iid_step(copy(st), replicate(hotel, BUCKETS, devs[:2]), step,
                          jnp.float32(0.3), root)
    np.testing.assert_allclose(np.asarray(ma), np.asarray(mb), rtol=1e-5)  # (loss, nll, mmd)
    moved = 0
    for col in ("params", "batch_stats"):
        for x, y, x0 in zip(*(jax.tree_util.tree_leaves(getattr(t, col)) for t in (a, b, st)),
                            strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=2e-6)
            moved += int(np.any(np.asarray(x) != np.asarray(x0)))
    assert moved > 10  # the step did update (not a comparison of two unchanged states)


def test_alpha_zero_skips_the_mmd_but_not_the_gradient(hotel):
    """A solo alpha = 0 run leaves the MMD out: the same update as computing it times 0."""
    cfg = Config(scene="hotel").replace(model={"variant": "base"},
                                        train={"alpha": 0.0, "batching": "iid"})
    from kagt_jax.data import IIDStep

    full = iid_plan(hotel, 128, BUCKETS, 0, 0, 256)[0]
    chunks = [c for c in full.chunks if c[1] == 8][:2]  # one shape: one compilation each
    n_real = sum(int((c[0] >= 0).sum()) for c in chunks)
    step = IIDStep(chunks, 0.9**n_real, n_real)
    d = to_device(hotel, BUCKETS)
    root = jax.random.PRNGKey(1)
    st = init_state(cfg, 100)
    copy = lambda t: jax.tree_util.tree_map(jnp.array, t)
    a, ma = StepPrograms(cfg).iid_step(copy(st), d, step, jnp.float32(0), root)
    # members=True always computes the MMD (a sweep's alpha is traced): vmap over one member.
    c, mc = StepPrograms(cfg, members=True).iid_step(
        jax.tree_util.tree_map(lambda x: x[None], copy(st)), d, step, jnp.zeros(1),
        root[None])
    assert np.isnan(ma.mmd) and np.isfinite(mc.mmd[0])
    np.testing.assert_allclose([ma.loss, ma.nll], [mc.loss[0], mc.nll[0]], rtol=1e-6)
    for x, y in zip(jax.tree_util.tree_leaves(a.params),
                    jax.tree_util.tree_leaves(c.params), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y)[0], atol=1e-6)
