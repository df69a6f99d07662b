"""Issue 32: calibrated sampling (tau, coherence chosen on val) and the learned sample set."""

import dataclasses
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.config import ModelConfig
from kagt_jax.data import load_split
from kagt_jax.evaluation.baselines import constant_velocity
from kagt_jax.evaluation.calibration import TAU_GRID, calibrate
from kagt_jax.evaluation.evaluate import Calibrated, SampleSetSource, evaluate_split
from kagt_jax.model.sample_set import (
    SetConfig,
    agent_frame,
    agent_tracks,
    rotate,
    set_loss,
    set_trajectories,
    unrotate,
)
from kagt_jax.model.sampling import SAMPLERS, sampler_noise
from kagt_jax.model.weights import load_social_stgcnn
from kagt_jax.training.sample_set import (
    extract,
    fit_arrays,
    load_sample_set,
    save_sample_set,
)

KEY = jax.random.PRNGKey(7)
BASE = ModelConfig(variant="base", reshape="reference")
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def hotel():
    test = load_split("hotel", "test")
    val = load_split("hotel", "val")
    return load_social_stgcnn("hotel"), test.subset(np.arange(120)), val.subset(np.arange(150))


def test_tau_one_is_the_paper_protocol_and_tau_zero_is_the_mean(hotel):
    v, test, _ = hotel
    plain = evaluate_split((BASE, v), test, 20, KEY, metrics=())
    one = evaluate_split(Calibrated((BASE, v), {"sampler": "mc", "tau": 1.0}), test, 20, KEY,
                         metrics=())
    np.testing.assert_array_equal(plain["ade"], one["ade"])
    zero = evaluate_split((BASE, v), test, 20, KEY, metrics=(), tau=0.0)
    np.testing.assert_allclose(zero["ade"], zero["mean_ade"], atol=1e-6)  # all samples = mean
    wide = evaluate_split((BASE, v), test, 20, KEY, metrics=(), tau=2.0)
    assert not np.allclose(wide["ade"], plain["ade"])


def test_calibration_picks_the_best_val_grid_point(hotel):
    v, _, val = hotel
    got = calibrate(BASE, v, val, samples=5, samplers=("mc",))["mc"]
    assert [g[0] for g in got["grid"]] == list(TAU_GRID)
    assert got["val_ade"] == min(g[2] for g in got["grid"])
    assert got["tau"] in TAU_GRID and got["coherence"] == 1.0
    # The Social-STGCNN Gaussians are over-dispersed: independent draws still want them
    # wider or narrower than 1 (any answer is allowed; it must be the grid's minimum).
    assert got["val_ade"] <= [g[2] for g in got["grid"] if g[0] == 1.0][0]


def test_rotation_round_trip_and_the_agent_frame():
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(3, 5, 2)).astype(np.float32))
    cs = agent_frame(jnp.asarray(rng.normal(size=(3, 8, 5, 2)).astype(np.float32)))
    np.testing.assert_allclose(np.linalg.norm(cs, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(unrotate(rotate(x, cs), cs), x, atol=1e-6)
    # The last heading points along +x in the agent frame; a walker standing still gets (1, 0).
    obs = jnp.zeros((1, 8, 2, 2)).at[0, :, 0].set(jnp.array([0.0, 0.3]))
    cs = agent_frame(obs)
    np.testing.assert_allclose(cs[0], [[0.0, 1.0], [1.0, 0.0]], atol=1e-6)
    np.testing.assert_allclose(rotate(obs[:, -1], cs)[0, 0], [0.3, 0.0], atol=1e-6)


def test_zero_offsets_are_constant_velocity():
    rng = np.random.default_rng(1)
    pos = np.cumsum(rng.normal(size=(2, 8, 3, 2)), axis=1).astype(np.float32)
    obs_rel = np.zeros_like(pos)
    obs_rel[:, 1:] = pos[:, 1:] - pos[:, :-1]
    tracks = agent_tracks(jnp.zeros((2, 3, 4, 12, 2)), jnp.asarray(obs_rel))
    traj = set_trajectories(tracks, jnp.asarray(obs_rel), jnp.asarray(pos[:, -1]))
    cv = constant_velocity(jnp.asarray(pos), 12)
    assert traj.shape == (4, 2, 12, 3, 2)
    for k in range(4):
        np.testing.assert_allclose(traj[k], cv, atol=1e-5)


def test_winner_takes_all_pulls_only_the_closest_sample():
    cfg = SetConfig(relax=0.0, mean_weight=0.0, fde_weight=0.0)
    gt = jnp.zeros((12, 2))
    tracks = jnp.stack([jnp.full((12, 2), 1.0), jnp.full((12, 2), 0.5), jnp.full((12, 2), 3.0)])
    g = jax.grad(lambda t: set_loss(t, gt, cfg))(tracks)
    assert float(jnp.abs(g[1]).sum()) > 0 and float(jnp.abs(g[0]).sum()) == 0
    np.testing.assert_allclose(set_loss(tracks, gt, cfg), 0.5 * np.sqrt(2), rtol=1e-5)


def test_the_set_is_a_sampler_without_noise():
    assert SAMPLERS["set"].learned and not SAMPLERS["mc"].learned
    with pytest.raises(ValueError, match="draws no noise"):
        sampler_noise("set", KEY, jnp.arange(2), 2, 20, 12)


def test_a_fitted_set_beats_its_start_and_evaluates_like_its_fit(hotel, tmp_path):
    """A short fit on the released Base's features of a few hotel windows (val: the same
    kind of split) lowers the val best-of-K ADE; saved and loaded, it scores the same
    through ``evaluate_split`` (batched windows, any batch size) as the fit measured."""
    v, test, val = hotel
    from kagt_jax.config import DataConfig

    dc = DataConfig()
    cfg = SetConfig(k=6, hidden=32, epochs=8, batch=128)  # the speed options as by default
    tr = extract(BASE, v, load_split("hotel", "train").subset(np.arange(300)), dc, copies=2,
                 speed_norm=cfg.speed_norm, copy_speed=cfg.copy_speed)
    va = extract(BASE, v, val, dc, speed_norm=cfg.speed_norm)
    assert tr["feats"].shape[1] == 95 and len(tr["gt"]) == len(tr["v"])
    sv, rep = fit_arrays(tr, va, cfg, log=None)
    # the untrained head's tracks are constant velocity (small offsets): the fit must beat
    # constant velocity's val ADE by a margin, not merely its own first epoch
    t = np.arange(1, va["gt"].shape[1] + 1)[:, None]
    cv_ade = np.linalg.norm(va["v"][:, None] * t - va["gt"], axis=-1).mean()
    assert rep["val_ade"] < 0.85 * cv_ade, (rep["val_ade"], cv_ade)
    assert rep["val_ade"] == min(h["val_ade"] for h in rep["history"])
    save_sample_set(tmp_path, sv, rep)
    sv2, cfg2 = load_sample_set(tmp_path)
    assert cfg2 == cfg
    src = SampleSetSource((BASE, v), (sv2, cfg2))
    a = evaluate_split(src, val, 6, KEY, metrics=())
    b = evaluate_split(src, val, 6, KEY, metrics=(), nodes_per_batch=128)
    np.testing.assert_allclose(a["ade"], b["ade"], atol=1e-6)
    np.testing.assert_allclose(a["ade"].mean(), rep["val_ade"], atol=1e-5)
    with pytest.raises(ValueError, match="has 6 samples"):
        evaluate_split(src, val, 20, KEY, metrics=())


def test_calibrated_choice_is_stored_with_the_run(tmp_path, monkeypatch):
    """``calibrate_folder`` writes its val choice and test numbers into result.json and
    leaves the paper-protocol numbers as they were (a committed Base run, grid cut short)."""
    import kagt_jax.evaluation.calibration as cal
    from kagt_repro import forecaster

    src = REPO / "results" / "runs" / "hotel-base-a0-s0"
    dst = tmp_path / src.name
    dst.mkdir()
    for f in ("best.npz", "config.json", "result.json", "best.json"):
        shutil.copy(src / f, dst / f)
    before = json.loads((dst / "result.json").read_text())
    monkeypatch.setattr(cal, "TAU_GRID", (0.8, 1.0))
    monkeypatch.setattr(cal, "COHERENCE_GRID", (1.0,))
    monkeypatch.setattr(cal, "COHERENT_TAU_GRID", (0.7,))
    monkeypatch.setattr(forecaster, "_test", lambda *a, **k: {"ade": 0.0, "fde": 0.0})
    got = forecaster.calibrate_folder(dst, log=lambda m: None)
    after = json.loads((dst / "result.json").read_text())
    assert after["calibrated"]["mc"]["tau"] in (0.8, 1.0)
    assert after["calibrated"]["coherent"]["tau"] == 0.7 == got["coherent"]["tau"]
    # (The committed run has its own calibration now; only that key may change.)
    assert ({k: v for k, v in after.items() if k != "calibrated"}
            == {k: v for k, v in before.items() if k != "calibrated"})


def test_set_per_pedestrian_errors_average_to_the_committed_result(tmp_path):
    """sample_set_per_ped.npz (the claims' input) is the committed set's evaluation; a
    sample_set.json that its arrays do not reproduce is refused."""
    from kagt_repro import per_ped

    src = REPO / "results" / "runs" / "hotel-st_graph-a0.3-s0-rb_tables"
    dst = tmp_path / src.name
    dst.mkdir()
    for f in ("best.npz", "config.json", "best.json", "sample_set.npz", "sample_set.json"):
        shutil.copy(src / f, dst / f)
    got = np.load(per_ped.add_set_per_ped(dst))
    rep = json.loads((src / "sample_set.json").read_text())["test"]
    assert len(got["ade"]) == rep["n_peds"]
    np.testing.assert_allclose(got["ade"].mean(), rep["ade"], atol=1e-5)
    if (src / per_ped.SET_PER_PED).is_file():
        np.testing.assert_allclose(got["ade"], np.load(src / per_ped.SET_PER_PED)["ade"],
                                   atol=1e-5)
    bad = json.loads((dst / "sample_set.json").read_text())
    bad["test"]["ade"] += 0.01
    (dst / "sample_set.json").write_text(json.dumps(bad))
    with pytest.raises(ValueError, match="averages to"):
        per_ped.add_set_per_ped(dst)


def test_the_final_comparison_counts_a_seed_only_with_all_five_scenes(tmp_path):
    import json
    import shutil

    from kagt_jax.config import SCENES
    from kagt_repro import final
    from kagt_repro.forecaster import RESULTS, folder_of

    runs = tmp_path / "runs"
    for sc in SCENES:  # seed 0 of the Base and KAGT everywhere, seed 1 of KAGT without zara2
        for bb, seeds in (("base", (0,)), ("rb", (0, 1) if sc != "zara2" else (0,))):
            for sd in seeds:
                src = folder_of(bb, sc, 0, RESULTS / "runs")
                dst = runs / folder_of(bb, sc, sd, runs).name
                dst.mkdir(parents=True)
                res = json.loads((src / "result.json").read_text())
                (dst / "result.json").write_text(json.dumps({**res, "ade": res["ade"] + sd}))
                shutil.copy(src / "per_ped.npz", dst / "per_ped.npz")
    data = final.collect(runs)
    assert list(data["Base"]) == [0] and list(data["KAGT rb"]) == [0]
    assert data["KAGT rb + learned set (unpaired)"] == {}  # no set fitted here
    assert data["kagt_plus (KAGT rb + learned set, paired)"] == {}
    rows = final.metric_rows(data)
    kagt = next(r for r in rows if r.startswith("| KAGT rb |"))
    want = sum(json.loads((folder_of("rb", sc, 0, RESULTS / "runs") / "result.json")
                          .read_text())["ade"] for sc in SCENES) / len(SCENES)
    assert kagt.split(" | ")[2] == f"{want:.3f}"  # one seed: its AVG, no sd
    assert final.seeds_needed({"diff": -0.02, "lo": -0.05, "hi": 0.01, "seeds": [0, 1, 2]}) == 7


def test_the_bases_screened_augmentations_train_the_base_with_kagts_options():
    """Rule 2b's runs (``bin/forecast.py --train``): the Base's recipe plus exactly the
    augmentation of KAGT's rbaug / rbrf, named where ``folder_of`` looks for them."""
    from kagt_jax.config import load_config
    from kagt_repro import forecaster as fc

    base = load_config(REPO / "configs" / "base.toml")
    for bb, kagt in (("baseaug", "rbaug"), ("baserf", "rbrf")):
        (spec,) = fc.train_specs([bb], ["eth"], [1])
        c, k = spec.cfg(), load_config(REPO / "configs" / "repro" / f"screen_{kagt}.toml")
        assert c.model == base.model and c.scene == "eth" and c.train.seed == 1
        aug = ("augment_rotate", "augment_speed", "augment_flip")
        # and the trainer of the committed runs, which their configs keep ("buckets")
        same = {a: getattr(base.train, a) for a in (*aug, "packing")}
        assert c.train.packing == k.train.packing == "buckets"
        assert dataclasses.replace(c.train, **same) == dataclasses.replace(base.train, seed=1)
        assert all(getattr(c.train, a) == getattr(k.train, a) for a in aug)
        assert fc.folder_of(bb, "eth", 1).name == spec.name


def test_the_committed_baseline_errors_are_a_fresh_evaluation():
    """results/baselines/scv_per_ped.npz and fan_per_ped.npz (read by the docs' claims
    instead of evaluating) are what evaluating sampled CV and the CV fan gives, on one
    scene."""
    from kagt_repro.per_ped import (
        FAN_PER_PED,
        SCV_PER_PED,
        _fan_per_ped,
        _scv_per_ped,
        fan_per_ped_evaluated,
        scv_per_ped_evaluated,
    )

    for path, stored, evaluated in ((SCV_PER_PED, _scv_per_ped, scv_per_ped_evaluated),
                                    (FAN_PER_PED, _fan_per_ped, fan_per_ped_evaluated)):
        assert path.is_file()
        got, fresh = stored("hotel"), evaluated("hotel")
        for k in ("ade", "fde"):
            np.testing.assert_allclose(got[k], fresh[k], atol=1e-5)
