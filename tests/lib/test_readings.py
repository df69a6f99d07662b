"""The KAGT readings (model.attn_act, attn_distance, spatial_norm; train.mmd_form, augment_*)."""

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from model_apply import apply

from kagt_jax.config import Config, ModelConfig, config_from_dict
from kagt_jax.data import load_split, make_batch
from kagt_jax.model.attention import attention_scores, distance_bias
from kagt_jax.model.losses import mmd_loss
from kagt_jax.model.network import TrajectoryModel, init_variables
from kagt_jax.training.augment import augment

# the committed study's reading (kagt_repro.readings "study"): each reading changed from it
STUDY = ModelConfig(attn_act="inner", attn_distance=False, spatial_norm="bn")
READINGS = {
    "block": dataclasses.replace(STUDY, attn_act="block"),
    "distance": dataclasses.replace(STUDY, attn_distance=True),
    "residual": dataclasses.replace(STUDY, spatial_norm="residual"),
    "layer": dataclasses.replace(STUDY, spatial_norm="layer", variant="s_graph"),
    "all": ModelConfig(attn_act="block", attn_distance=True, spatial_norm="residual"),
}


@pytest.fixture(scope="module")
def windows():
    s = load_split("zara1", "test")
    order = np.argsort(-s.n)
    return s, order[[0, 3, 50, 200, 400]]


def _init(cfg):
    model = TrajectoryModel(cfg)
    x = jnp.zeros((1, 8, 4, 2))
    v = dict(model.init(jax.random.PRNGKey(1), x, jnp.ones((1, 4)), obs_pos=x))
    v["batch_stats"] = jax.tree_util.tree_map(lambda a: a + 0.3, v["batch_stats"])
    return model, v


@pytest.mark.parametrize("name", ["all", "layer"])  # "all": block + distance + residual
def test_padding_and_translation_invariance(name, windows):
    s, idx = windows
    model, v = _init(READINGS[name])
    nmax = int(s.n[idx].max())
    small, big = make_batch(s, idx, nmax), make_batch(s, idx, nmax + 5)
    for train in (False, True):
        kw = {"mutable": ["batch_stats"]} if train else {}
        a = apply(model, v, small.rel[:, :8], small.mask, train=train,
                  obs_pos=small.pos[:, :8], **kw)
        b = apply(model, v, big.rel[:, :8], big.mask, train=train,
                  obs_pos=big.pos[:, :8] + 37.0, **kw)  # another origin, more padding
        if train:
            a, b = a[0], b[0]
        a, b = np.asarray(a), np.asarray(b)
        for j, w in enumerate(idx):
            n = int(s.n[w])
            np.testing.assert_allclose(b[j, :, :n], a[j, :, :n], atol=2e-5)
            assert np.all(b[j, :, n:] == 0)
        assert np.all(np.isfinite(b))


def test_readings_change_the_model_and_name_their_parameters(windows):
    s, idx = windows
    b = make_batch(s, idx, int(s.n[idx].max()))
    outs = {}
    for name, cfg in READINGS.items():
        model, v = _init(cfg)
        outs[name] = np.asarray(model.apply(v, b.rel[:, :8], b.mask, obs_pos=b.pos[:, :8]))
    _, v0 = _init(STUDY)
    o0 = np.asarray(TrajectoryModel(STUDY).apply(v0, b.rel[:, :8], b.mask))
    for name, o in outs.items():
        if name not in ("layer", "distance"):  # layer: another variant, not comparable
            assert not np.allclose(o, o0, atol=1e-4), name
    # At initialisation the distance term changes the spatial graphs a lot (and the output
    # only a little): compare the graphs.
    kw = {"return_graphs": True, "obs_pos": b.pos[:, :8]}
    g0 = TrajectoryModel(STUDY).apply(v0, b.rel[:, :8], b.mask, **kw)[1]["spatial"]
    model, v = _init(READINGS["distance"])
    g1 = model.apply(v, b.rel[:, :8], b.mask, **kw)[1]["spatial"]
    assert np.abs(np.asarray(g1) - np.asarray(g0)).max() > 0.1
    p_dist = _init(READINGS["distance"])[1]["params"]["spatial_attn"]
    assert "dist_w" in p_dist and p_dist["dist_w"].shape == (4,)
    p_block = _init(READINGS["block"])[1]["params"]
    assert "prelu" not in p_block["spatial_attn"] and "prelu" not in p_block["temporal_attn"]
    p_ln = _init(READINGS["layer"])[1]
    assert "spatial_ln" in p_ln["params"] and "tcn_bn1" not in p_ln["batch_stats"]


def test_model_checks_its_input_shapes():
    model, v = _init(ModelConfig())
    with pytest.raises(AssertionError):
        model.apply(v, jnp.zeros((1, 8, 4, 3)), jnp.ones((1, 4)))
    with pytest.raises(AssertionError):
        model.apply(v, jnp.zeros((1, 8, 4, 2)), jnp.ones((1, 5)))


def test_distance_model_needs_positions():
    model, v = _init(READINGS["distance"])
    with pytest.raises(ValueError, match="obs_pos"):
        model.apply(v, jnp.zeros((1, 8, 4, 2)), jnp.ones((1, 4)))


def test_distance_bias_prefers_near_pairs():
    # Equal queries and keys: the logits are the distance term alone, so each row's
    # weights fall with distance; padded nodes take no weight.
    pos = jnp.asarray([[[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [0.0, 9.0]]])
    mask = jnp.asarray([[1.0, 1.0, 1.0, 0.0]])
    q = jnp.ones((1, 4, 2, 8))
    bias = distance_bias(pos, mask, jnp.asarray([1.0, 0.5]))
    np.testing.assert_allclose(bias[0, 0, 0], [0.0, -1.0, -3.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(bias[0, 1, 0, 2], -1.5, atol=1e-6)
    s = np.asarray(attention_scores(q, q, mask, bias))
    assert s[0, 0, 0, 0] > s[0, 0, 0, 1] > s[0, 0, 0, 2] > 0 and s[0, 0, 0, 3] == 0
    np.testing.assert_allclose(s[0, 0, 0, 1] / s[0, 0, 0, 2], np.exp(2.0), rtol=1e-5)
    # The gradient at zero distance (the diagonal) is finite.
    g = jax.grad(lambda p: jnp.sum(distance_bias(p, mask, jnp.ones(2))))(pos)
    assert np.all(np.isfinite(np.asarray(g)))


def test_unsquared_mmd_is_the_root_of_the_squared():
    rng = np.random.default_rng(0)
    out = jnp.asarray(rng.normal(size=(3, 12, 5, 5)).astype(np.float32)) * 0.3
    tgt = jnp.asarray(rng.normal(size=(3, 12, 5, 2)).astype(np.float32)) * 0.3
    mask = jnp.ones((3, 5))
    key = jax.random.PRNGKey(0)
    sq = float(mmd_loss(key, out, tgt, mask))
    un = float(mmd_loss(key, out, tgt, mask, form="unsquared"))
    assert sq > 0
    np.testing.assert_allclose(un, np.sqrt(sq + 1e-8), rtol=1e-5)


def test_augment_rotates_and_scales_each_window_rigidly():
    rng = np.random.default_rng(0)
    pos = jnp.asarray(rng.normal(size=(6, 20, 3, 2)).astype(np.float32))
    rel = jnp.asarray(rng.normal(size=(6, 20, 3, 2)).astype(np.float32))
    key = jax.random.PRNGKey(3)
    p0, r0 = augment(key, pos, rel, False, 1.0)
    assert p0 is pos and r0 is rel
    p1, r1 = augment(key, pos, rel, True, 1.0)  # rotation: norms and distances kept
    np.testing.assert_allclose(np.linalg.norm(r1, axis=-1), np.linalg.norm(rel, axis=-1),
                               rtol=1e-5)
    assert not np.allclose(r1, rel, atol=1e-3)
    p2, r2 = augment(key, pos, rel, True, 2.0)  # one factor per window, within [1/2, 2]
    ratio = np.linalg.norm(r2, axis=-1) / np.linalg.norm(rel, axis=-1)
    per_window = ratio.reshape(6, -1)
    np.testing.assert_allclose(per_window, np.broadcast_to(per_window[:, :1], per_window.shape),
                               rtol=1e-4)
    assert np.all(per_window > 0.5 - 1e-6) and np.all(per_window < 2.0 + 1e-6)
    assert len(np.unique(per_window[:, 0].round(4))) == 6
    # The same transform for positions and displacements: rel stays pos[t] - pos[t-1].
    np.testing.assert_allclose(np.asarray(p2[:, 1:] - p2[:, :-1]),
                               np.asarray(jnp.einsum("btnk,bkl->btnl",
                                                     pos[:, 1:] - pos[:, :-1],
                                                     _matrix(p2, pos))), atol=1e-4)
    again = augment(key, pos, rel, True, 2.0)
    np.testing.assert_array_equal(np.asarray(again[1]), np.asarray(r2))


def test_augment_flip_mirrors_half_the_windows_and_keeps_the_other_streams():
    rng = np.random.default_rng(1)
    pos = jnp.asarray(rng.normal(size=(64, 20, 3, 2)).astype(np.float32))
    rel = jnp.asarray(rng.normal(size=(64, 20, 3, 2)).astype(np.float32))
    key = jax.random.PRNGKey(5)
    p, r = augment(key, pos, rel, False, 1.0, flip=True)
    det = np.linalg.det(_matrix(p, pos))
    np.testing.assert_allclose(np.abs(det), 1.0, atol=1e-4)  # rigid: a mirror or nothing
    flipped = det < 0
    assert 16 < flipped.sum() < 48
    np.testing.assert_allclose(np.asarray(r)[flipped][..., 1], -np.asarray(rel)[flipped][..., 1],
                               atol=1e-6)
    np.testing.assert_array_equal(np.asarray(r)[~flipped], np.asarray(rel)[~flipped])
    # With rotation too: the rotation angles are the ones a run without the flip draws.
    _, r_rot = augment(key, pos, rel, True, 1.0)
    _, r_both = augment(key, pos, rel, True, 1.0, flip=True)
    np.testing.assert_allclose(np.asarray(r_both)[~flipped], np.asarray(r_rot)[~flipped],
                               atol=1e-6)


def _matrix(new, old):
    """The per-window 2x2 map from ``old`` to ``new`` points (least squares)."""
    o = np.asarray(old).reshape(old.shape[0], -1, 2)
    n = np.asarray(new).reshape(new.shape[0], -1, 2)
    return np.stack([np.linalg.lstsq(o[b], n[b], rcond=None)[0] for b in range(o.shape[0])])


def test_readings_are_validated_and_load_from_toml_tables():
    ok = config_from_dict({"model": {"attn_act": "block", "attn_distance": True,
                                     "spatial_norm": "layer"},
                           "train": {"mmd_form": "unsquared", "augment_rotate": True,
                                     "augment_speed": 1.5}})
    assert ok.model.spatial_norm == "layer" and ok.train.augment_speed == 1.5
    for sec, key, bad in (("model", "attn_act", "outer"), ("model", "spatial_norm", "ln"),
                          ("train", "mmd_form", "cubed"), ("train", "augment_speed", 0.5)):
        with pytest.raises(ValueError, match=key):
            config_from_dict({sec: {key: bad}})
    assert dataclasses.asdict(Config())["model"]["attn_act"] == "block"  # the chosen "rb"


def test_an_old_config_is_refused_until_migrated_then_read_as_it_was_trained(tmp_path):
    """A config.json from before the readings and packed rows existed (the committed
    study's) is refused, not read with today's defaults; scripts/migrate_runs.py writes what
    such a run was trained with into it."""
    import json
    import subprocess
    import sys

    from kagt_jax.config import REQUIRED_RUN_FIELDS, load_json_config
    from kagt_jax.errors import UserError

    c = Config()
    d = c.to_dict()
    for sec, k in REQUIRED_RUN_FIELDS:
        del d[sec][k]
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(d))
    with pytest.raises(UserError, match="migrate_runs.py"):
        load_json_config(run / "config.json")
    script = Path(__file__).resolve().parents[2] / "scripts" / "migrate_runs.py"
    check = [sys.executable, str(script), "--check", str(tmp_path)]
    assert subprocess.run(check, capture_output=True).returncode == 1
    subprocess.run([sys.executable, str(script), str(tmp_path)], check=True,
                   capture_output=True)
    assert subprocess.run(check, capture_output=True).returncode == 0
    old = load_json_config(run / "config.json")
    assert old.model == dataclasses.replace(c.model, attn_act="inner", attn_distance=False,
                                            spatial_norm="bn")
    assert old.train.mmd_form == "squared" and old.train.packing == "buckets"
    # A complete config.json keeps what it says.
    (tmp_path / "new.json").write_text(json.dumps(c.to_dict()))
    assert load_json_config(tmp_path / "new.json") == c


def test_the_jitted_init_is_the_eager_init():
    """``network.init_variables`` (one jitted program, fast to compile) gives the variables
    of flax's eager ``model.init``, bit for bit: the reading with the most parameters."""
    model, eager = _init(READINGS["all"])
    got = init_variables(model, jax.random.PRNGKey(1))
    got["batch_stats"] = jax.tree_util.tree_map(lambda a: a + 0.3, got["batch_stats"])
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(eager)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(eager),
                    strict=True):
        np.testing.assert_array_equal(a, b)
