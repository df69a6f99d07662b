"""Named pretrained models (``--weights kagt``, ``t_graph``, ...): committed runs, the seed
chosen by validation NLL, leave-one-out per scene."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kagt_jax.evaluation.predict import Predictor
from kagt_jax.evaluation.sources import PRETRAINED, pretrained_run, pretrained_source
from kagt_jax.model.weights import WeightsError
from kagt_jax.training.sample_set import load_sample_set

REPO = Path(__file__).resolve().parents[2]
RUNS = REPO / "results" / "runs"


@pytest.mark.parametrize("name", [n for n, e in PRETRAINED.items()
                                  if not e.sample_set])
def test_each_scene_gets_its_held_out_run_with_the_best_val_nll(name, tmp_path):
    e = PRETRAINED[name]
    suffix = f"-{e.tag}" if e.tag else ""
    roots = [RUNS]
    if e.tag:
        # The chosen reading's runs are committed as they finish: check the choice on
        # stand-ins named like them (the study's runs' best.json and config.json), with a
        # decoy of another tag that is better and must not be picked; and on whatever of
        # the real ones exists.
        roots = [tmp_path]
        for scene in ("eth", "zara2"):
            for sd in range(3):
                src = RUNS / f"{scene}-{e.variant}-a{e.alpha:g}-s{sd}"
                for dst in (tmp_path / (src.name + suffix), tmp_path / (src.name + "-other")):
                    dst.mkdir()
                    for f in ("best.json", "config.json"):
                        (dst / f).write_bytes((src / f).read_bytes())
                if sd == 1:
                    (tmp_path / (src.name + "-other") / "best.json").write_text(
                        json.dumps({"epoch": 1, "val_loss": -99.0}))
    for root in roots:
        for scene in ("eth", "zara2"):
            got = pretrained_run(name, scene, root)
            cands = sorted(root.glob(f"{scene}-{e.variant}-a{e.alpha:g}-s[012]{suffix}"))
            assert len(cands) == 3
            vals = {c: json.loads((c / "best.json").read_text())["val_loss"] for c in cands}
            assert got == min(vals, key=vals.get)
            assert json.loads((got / "config.json").read_text())["scene"] == scene
    if e.tag:
        for scene in ("eth", "hotel", "univ", "zara1", "zara2"):
            real = sorted(RUNS.glob(f"{scene}-{e.variant}-a{e.alpha:g}-s[012]{suffix}"))
            if real:
                vals = {c: json.loads((c / "best.json").read_text())["val_loss"] for c in real}
                assert pretrained_run(name, scene, RUNS) == min(vals, key=vals.get)
                # the package's bundle holds that pick (an installed wheel has no results/)
                assert pretrained_run(name, scene).name == min(vals, key=vals.get).name
            else:
                with pytest.raises(WeightsError, match="no committed run"):
                    pretrained_run(name, scene)


def test_kagt_plus_is_kagt_rb_with_its_sample_set_picked_by_the_sets_val_ade():
    """The forecaster (issue 32): per scene, among the KAGT rb runs that have a fitted sample
    set, the one whose set has the lowest validation best-of-20 ADE; its samples in the
    Predictor are the set's (deterministic), and sample 0 is the mean."""
    from kagt_jax.training.sample_set import SET_JSON

    for scene in ("eth", "hotel", "univ", "zara1", "zara2"):
        cands = sorted(RUNS.glob(f"{scene}-st_graph-a0.3-s[012]-rb_tables"))
        vals = {c: json.loads((c / SET_JSON).read_text())["val_ade"] for c in cands
                if (c / SET_JSON).is_file()}
        if not vals:
            continue
        assert pretrained_run("kagt_plus", scene, RUNS) == min(vals, key=vals.get)
        assert pretrained_run("kagt_plus", scene).name == min(vals, key=vals.get).name
    p = Predictor.from_spec("kagt_plus:hotel")
    obs = np.cumsum(np.full((3, 8, 2), 0.4, np.float32), axis=1) + \
        np.array([[0, 0], [2, 0], [0, 3]], np.float32)[:, None]
    a = p.predict(obs, samples=20)
    b = p.predict(obs, samples=20, key=np.array([0, 7], np.uint32))
    assert a.samples.shape == (20, 3, 12, 2)
    np.testing.assert_array_equal(a.samples, b.samples)  # a set, not a draw
    np.testing.assert_allclose(a.mean, a.samples[0], atol=1e-6)
    with pytest.raises(ValueError, match="has 20 samples"):
        p.predict(obs, samples=21)
    # Paired across pedestrians (rule 5): the same 20 tracks per pedestrian as the unpaired
    # set, in another order.
    assert p.sample_set[1].assign
    from kagt_jax.evaluation.sources import pretrained_sample_set

    assert pretrained_sample_set("kagt", pretrained_run("kagt", "hotel")) is None
    raw = Predictor.from_run(pretrained_run("kagt_plus", "hotel"),
                             sample_set=load_sample_set(pretrained_run("kagt_plus", "hotel")))
    assert not raw.sample_set[1].assign
    c = raw.predict(obs, samples=20).samples
    for i in range(3):
        assert sorted(map(bytes, c[:, i])) == sorted(map(bytes, a.samples[:, i]))


def test_calibrated_rows_use_each_runs_own_choice(tmp_path):
    """--calibrated: a named model scored with the tau (and coherence) stored with its runs;
    a run without a calibration is a clear error."""
    from kagt_jax.evaluation.evaluate import Calibrated
    from kagt_jax.evaluation.sources import calibrated_source, calibration_of

    run = pretrained_run("kagt", "hotel")
    if calibration_of(run) is None:
        with pytest.raises(WeightsError, match="no mc calibration"):
            calibrated_source("kagt:hotel", "mc")
        return
    row, src = calibrated_source("kagt:hotel", "mc")
    assert isinstance(src, Calibrated) and "calibrated mc" in row
    assert src.for_scene("hotel")["tau"] == calibration_of(run)["mc"]["tau"]


def test_the_bundle_is_what_validation_picks_from_the_committed_runs():
    """kagt_jax/assets/pretrained holds, byte for byte, the runs of results/runs that the
    named models pick (and the stored scv spreads): scripts/bundle_pretrained.py --check."""
    r = subprocess.run([sys.executable, str(REPO / "scripts" / "bundle_pretrained.py"),
                        "--check"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stdout + r.stderr


def test_unknown_scene_is_a_clear_error_and_fixed_scene_serves_any_data(tmp_path):
    with pytest.raises(WeightsError, match="kagt:SCENE"):
        pretrained_run("kagt", "pets")
    _, src = pretrained_source("kagt:zara1")
    cfg_model, variables = src("pets")
    assert cfg_model.variant == "st_graph" and "params" in variables
    p = Predictor.from_spec("base:hotel")
    out = p.predict(np.cumsum(np.full((2, 8, 2), 0.4, np.float32), axis=1), samples=3)
    assert out.samples.shape == (3, 2, 12, 2)
    # "kagt" is the chosen reading (its attention sees distances): it predicts from the
    # Python API, and moving the whole scene moves its samples with it
    k = Predictor.from_spec("kagt:hotel")
    obs = np.cumsum(np.full((3, 8, 2), 0.4, np.float32), axis=1) + \
        np.array([[0, 0], [2, 0], [0, 3]], np.float32)[:, None]
    a, b = k.predict(obs, samples=4), k.predict(obs + 50.0, samples=4)
    assert a.samples.shape == (4, 3, 12, 2)
    np.testing.assert_allclose(b.samples - 50.0, a.samples, atol=1e-3)
    with pytest.raises(WeightsError, match="base:SCENE"):
        Predictor.from_spec("base")


def test_eval_cli_weights_name_matches_the_run_folder(tmp_path):
    run = pretrained_run("t_graph", "hotel")
    outs = {}
    # --streams 1: the committed baselines' evaluation predates the named random streams
    for key, args in (("named", ["--weights", "t_graph,social-stgcnn", "--baselines", "scv",
                                 "--streams", "1"]),
                      ("run", ["--run", str(run), "--no-baselines", "--streams", "1"])):
        r = subprocess.run([sys.executable, str(REPO / "bin" / "eval.py"), *args, "--scene",
                            "hotel", "--samples", "20", "--json",
                            str(tmp_path / f"{key}.json")], capture_output=True, text=True,
                           cwd=REPO)
        assert r.returncode == 0, r.stderr
        res = json.loads((tmp_path / f"{key}.json").read_text())
        outs[key] = next(iter(res["models"].values()))["scenes"]["hotel"]
        if key == "named":  # a comma list gives one row each; scv beside them
            assert len(res["models"]) == 3 and "scv" in res["models"]
            # K = 20, seed 0: the spreads stored with the baselines, not chosen again
            assert "stored in results/baselines/mc.json" in r.stderr
            assert "scv hotel: heading sd" not in r.stderr
            # ... so the row is the committed baseline evaluation's, to the digit
            stored = json.loads((REPO / "results" / "baselines" / "mc.json").read_text())
            assert res["models"]["scv"]["scenes"]["hotel"]["ade"] == pytest.approx(
                stored["models"]["scv"]["scenes"]["hotel"]["ade"], abs=1e-6)
    assert outs["named"]["ade"] == outs["run"]["ade"] and outs["named"]["nll"] == outs["run"]["nll"]


def test_stored_scv_spreads_need_the_same_k_seed_and_every_scene(tmp_path):
    from kagt_jax.evaluation.sources import stored_scv_spreads

    stored = stored_scv_spreads(["hotel", "eth"], 20, 0)
    got = json.loads((REPO / "results" / "baselines" / "mc.json").read_text())["scv_spreads"]
    assert stored == {s: (got[s]["heading_sd"], got[s]["speed_sd"]) for s in ("hotel", "eth")}
    assert stored_scv_spreads(["hotel"], 5, 0) is None  # chosen with another K
    assert stored_scv_spreads(["hotel"], 20, 1) is None  # ... or another seed
    assert stored_scv_spreads(["hotel", "pets"], 20, 0) is None  # a scene it lacks
    assert stored_scv_spreads(["hotel"], 20, 0, path=tmp_path / "none.json") is None


def test_old_names_are_the_new_ones_with_a_notice(capsys, monkeypatch):
    from kagt_jax.evaluation import sources
    from kagt_jax.evaluation.sources import ALIASES, parse_pretrained

    monkeypatch.setattr(sources, "_NOTED", set())  # the notice comes once per process
    assert ALIASES == {"kagt_rb": "kagt", "s_graph_rb": "s_graph", "t_graph_rb": "t_graph"}
    assert parse_pretrained("kagt_rb:hotel") == ("kagt", "hotel")
    assert "kagt_rb is now called kagt" in capsys.readouterr().err
    assert parse_pretrained("kagt") == ("kagt", None)


def test_the_all_scenes_models_serve_new_places_and_say_what_they_saw(capsys):
    """``NAME:all`` (issue 54): one model trained on all five scenes' training files, for data
    from elsewhere; a name without one says which names have one; evaluating it says that an
    ETH/UCY test file holds recordings it trained on."""
    from kagt_jax.pretrained import ALL_SCENE

    for name in ("kagt", "kagt_plus"):
        run = pretrained_run(name, "all")
        assert run.name.startswith(f"{ALL_SCENE}-st_graph-a0.3-s0-")
        assert run.name.endswith(PRETRAINED[name].params["all_tag"])
        assert (run / "best.npz").is_file()
    assert (pretrained_run("kagt_plus", "all") / "sample_set.npz").is_file()
    p = Predictor.from_spec("kagt_plus:all")
    assert p.sample_set is not None and p.sample_set[1].assign  # paired, as kagt_plus is
    obs = np.cumsum(np.full((3, 8, 2), 0.4), axis=1) + np.array([[0, 0], [2, 0], [0, 3]])[:, None]
    out = p.predict(obs, samples=20)
    assert out.samples.shape == (20, 3, 12, 2) and np.isfinite(out.samples).all()
    with pytest.raises(WeightsError, match=r"'base' has no all-scenes model \(base:all\); "
                                           r"those that do: kagt:all, kagt_plus:all"):
        pretrained_run("base", "all")
    capsys.readouterr()
    pretrained_source("kagt:all")
    assert "scores data it has seen" in capsys.readouterr().err
