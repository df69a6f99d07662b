"""Issue 49: the set head that reads each pedestrian in units of its own speed
(``SetConfig.speed_norm``) and the sped-up training copies (``SetConfig.copy_speed``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import DataConfig, ModelConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split
from kagt_jax.model.sample_set import (
    SPEED_FLOOR_M,
    SetConfig,
    agent_speed,
    agent_tracks,
    set_features,
)
from kagt_jax.model.weights import load_social_stgcnn
from kagt_jax.training.sample_set import extract, fit_arrays

BASE = ModelConfig(variant="base", reshape="reference")


def _scene(seed=0, B=2, N=4):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, size=(B, 1, N))
    head = np.stack([np.cos(th), np.sin(th)], -1) * rng.uniform(0.3, 1.2, size=(B, 1, N, 1))
    step = head + rng.normal(size=(B, 8, N, 2)) * 0.05
    rel = np.concatenate([np.zeros((B, 1, N, 2)), step[:, 1:]], 1).astype(np.float32)
    pos = (np.cumsum(rel, 1) + rng.normal(size=(B, 1, N, 2)) * 3).astype(np.float32)
    out = rng.normal(size=(B, 12, N, 5)).astype(np.float32) * 0.3
    enc = rng.normal(size=(B, 8, N, 5)).astype(np.float32)
    return pos, rel, np.ones((B, N), np.float32), out, enc


def test_in_speed_units_a_scene_twice_as_fast_reads_the_same():
    """The whole scene twice as fast and twice as far apart (the backbone's means doubled,
    its sigmas too): with ``speed_norm`` every feature is what it was, and the same offsets
    give tracks twice as long; without it the features change."""
    pos, rel, mask, out, enc = _scene()
    assert float(agent_speed(jnp.asarray(rel)).min()) > 2 * SPEED_FLOOR_M  # above the floor
    out2 = out.copy()
    out2[..., 0:2] *= 2
    out2[..., 2:4] += np.log(2.0)
    f1 = set_features(rel, pos, mask, out, enc, speed_norm=True)
    f2 = set_features(2 * rel, 2 * pos, mask, out2, enc, speed_norm=True)
    np.testing.assert_allclose(f1, f2, atol=1e-5)
    g1 = set_features(rel, pos, mask, out, enc)
    g2 = set_features(2 * rel, 2 * pos, mask, out2, enc)
    assert float(jnp.abs(g1 - g2).max()) > 0.1
    off = jnp.asarray(np.random.default_rng(1).normal(size=(2, 4, 3, 12, 2)), jnp.float32)
    t1 = agent_tracks(off, jnp.asarray(rel), speed_norm=True)
    t2 = agent_tracks(off, jnp.asarray(2 * rel), speed_norm=True)
    np.testing.assert_allclose(2 * t1, t2, atol=1e-5)


def test_a_standing_walker_is_read_at_the_floor_speed():
    rel = jnp.zeros((1, 8, 1, 2))
    assert float(agent_speed(rel)[0, 0]) == pytest.approx(SPEED_FLOOR_M)


@pytest.mark.parametrize("cfg", [SetConfig(k=6, hidden=32, epochs=4, batch=128,
                                           speed_norm=True, copy_speed=2.0)], ids=["sn_saug"])
def test_a_speed_head_evaluates_as_its_fit_measured(cfg):
    """Fitted on flat arrays (its offsets times ``s``), served through the evaluation's
    batched sampler (``agent_tracks`` with ``speed_norm``): the same val best-of-K."""
    v = load_social_stgcnn("hotel")
    dc = DataConfig()
    tr = extract(BASE, v, load_split("hotel", "train").subset(np.arange(200)), dc, copies=2,
                 speed_norm=True, copy_speed=2.0)
    val = load_split("hotel", "val").subset(np.arange(100))
    va = extract(BASE, v, val, dc, speed_norm=True)
    assert va["s"].min() >= SPEED_FLOOR_M and va["s"].max() > SPEED_FLOOR_M
    sv, rep = fit_arrays(tr, va, cfg, log=None)
    got = evaluate_split(SampleSetSource((BASE, v), (sv, cfg)), val, 6, jax.random.PRNGKey(0),
                         metrics=())
    np.testing.assert_allclose(got["ade"].mean(), rep["val_ade"], atol=1e-5)


def test_the_committed_refit_files_agree_and_the_claim_is_computed_from_them():
    """Each refitted set's per-pedestrian errors average to its recorded test numbers, and
    the claim's difference is the mean of the per-seed differences it bootstraps."""
    import json

    from kagt_repro import set_speed as S
    from kagt_repro.forecaster import ALL_SCENES

    sets = json.loads((S.REFIT / "sets.json").read_text())
    new, old = S.refit_per_ped(), S.previous_per_ped()
    for sd in S.SEEDS:
        for sc in ALL_SCENES:
            t = sets[S.run_folder(sc, sd).name]["test"]
            assert new[sd][sc]["ade"].mean() == pytest.approx(t["ade"], abs=1e-5)
            assert new[sd][sc]["fde"].mean() == pytest.approx(t["fde"], abs=1e-5)
            assert len(old[sd][sc]["ade"]) == len(new[sd][sc]["ade"])
    c = S.claims()[0]
    lo, hi = c["ade"]["lo"], c["ade"]["hi"]
    assert lo <= c["ade"]["diff"] <= hi and c["ade"]["seeds"] == list(S.SEEDS)


def test_the_screening_rules_choose_by_their_margins(tmp_path):
    """``set_speed.choose`` (x1 within 0.005 m of control, x2 5% below it) and
    ``set_copies.choose`` and ``set_basis.choose`` (x1 0.005 m below their control) on
    hand-made cell files."""
    import json

    from kagt_repro import set_basis, set_copies, set_speed

    def cell(out, label, x1, x2):
        for sc, sd in set_speed.SCREEN_CELLS:
            st = {"1": {"ade": x1 / 2, "fde": x1 / 2}, "2": {"ade": x2 / 2, "fde": x2 / 2}}
            (out / f"{sc}-s{sd}-{label}.json").write_text(json.dumps(
                {"scene": sc, "seed": sd, "label": label, "stress": {"scales": st}}))

    a = tmp_path / "speed"
    a.mkdir()
    cell(a, "control", 0.46, 1.10)
    cell(a, "sn", 0.464, 1.04)  # x1 +0.004: eligible; x2 -5.5%: chosen
    cell(a, "saug", 0.47, 0.90)  # x1 +0.01: not eligible, however good at x2
    assert set_speed.choose(a)["chosen"] == "sn"
    cell(a, "sn", 0.464, 1.06)  # x2 only -3.6%
    assert set_speed.choose(a)["chosen"] == "control"
    b = tmp_path / "copies"
    b.mkdir()
    cell(b, "copies2", 0.46, 1.1)
    cell(b, "copies4", 0.456, 1.0)  # 0.004 better: within the margin
    assert set_copies.choose(b)["chosen"] == "copies2"
    cell(b, "copies8", 0.454, 1.2)
    assert set_copies.choose(b)["chosen"] == "copies8"
    c = tmp_path / "basis"
    c.mkdir()
    cell(c, "control", 0.46, 1.1)  # the file in ``out`` wins over the speed screening's
    cell(c, "anchors", 0.4555, 1.3)
    assert set_basis.choose(c)["chosen"] == "control"
    cell(c, "basis6", 0.4549, 1.3)
    assert set_basis.choose(c)["chosen"] == "basis6"


def test_the_social_rule_on_hand_made_cells_and_on_the_committed_screening(tmp_path):
    """``set_social.choose``: (a) per agent 0.005 m below control with a joint not above it;
    (b) per agent within 0.005 m and the joint 5% below; else control. On the committed
    screening (results/set_social): control, with the means the cells' files give."""
    import json

    from kagt_repro import set_social

    def cell(out, label, agent, joint):
        for sc, sd in set_social.SCREEN_CELLS:
            v = {"ade": agent / 2, "fde": agent / 2, "joint_ade": joint / 2,
                 "joint_fde": joint / 2}
            (out / f"{sc}-s{sd}-{label}.json").write_text(json.dumps(
                {"scene": sc, "seed": sd, "label": label, "val": v, "val_paired": v}))

    cell(tmp_path, "control", 0.46, 1.2)
    cell(tmp_path, "social1", 0.454, 1.21)  # 0.006 better per agent, joint above: not (a)
    assert set_social.choose(tmp_path)["chosen"] == "control"
    cell(tmp_path, "social1", 0.454, 1.19)  # ... and the joint not above: (a)
    assert set_social.choose(tmp_path)["why"] == "(a) per-agent"
    cell(tmp_path, "social1", 0.464, 1.13)  # within the margin, joint 5.8% lower: (b)
    assert set_social.choose(tmp_path)["chosen"] == "social1"
    assert set_social.choose(tmp_path)["why"] == "(b) joint"
    got = set_social.choose()
    assert got["chosen"] == "control" and got["complete"] == ["control", "social1",
                                                              "social1_joint"]
    files = {p.stem: json.loads(p.read_text()) for p in set_social.OUT.glob("*-s0-*.json")}
    want = sum(files[f"{sc}-s0-social1"]["val"][k] for sc, _ in set_social.SCREEN_CELLS
               for k in ("ade", "fde")) / 3
    assert abs(got["agent"]["social1"] - want) < 1e-12
