"""The claims' paired bootstrap (kagt_repro.claims) and the per-pedestrian files it reads."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from kagt_jax.config import SCENES
from kagt_repro.claims import paired_bootstrap, verdict
from kagt_repro.results import PER_PED, add_per_ped, load_per_ped

REPO = Path(__file__).resolve().parents[2]
SIZES = {"eth": 30, "hotel": 50, "univ": 400, "zara1": 80, "zara2": 120}


def _runs(fn, seeds=(0, 1, 2), rng=None):
    rng = rng or np.random.default_rng(1)
    return {s: {sc: fn(s, sc, rng.uniform(0.2, 1.5, SIZES[sc])) for sc in SCENES}
            for s in seeds}


def test_equal_runs_cannot_tell_and_a_constant_gap_is_exact():
    b = _runs(lambda s, sc, x: x)
    same = paired_bootstrap(b, b, reps=200)
    assert same["diff"] == same["lo"] == same["hi"] == 0.0
    assert verdict(same) == "cannot tell at this many seeds"
    better = {s: {sc: v - 0.1 for sc, v in d.items()} for s, d in b.items()}
    ci = paired_bootstrap(better, b, reps=200)
    assert ci["diff"] == pytest.approx(-0.1) and ci["lo"] == pytest.approx(-0.1)
    assert ci["hi"] == pytest.approx(-0.1) and verdict(ci) == "holds"
    assert verdict(paired_bootstrap(b, better, reps=200)) == "does not hold"
    assert verdict(None) == "not measurable yet"


def test_point_estimate_is_the_avg_over_scenes_of_the_seed_mean_and_the_draw_is_fixed():
    rng = np.random.default_rng(2)
    b = _runs(lambda s, sc, x: x, rng=rng)
    a = _runs(lambda s, sc, x: x, rng=rng)
    by_hand = np.mean([np.mean([a[s][sc].mean() - b[s][sc].mean() for s in a])
                       for sc in SCENES])
    ci = paired_bootstrap(a, b, reps=300)
    assert ci["diff"] == pytest.approx(by_hand, abs=1e-12)
    assert ci["lo"] <= ci["diff"] <= ci["hi"]
    assert paired_bootstrap(a, b, reps=300) == ci  # a fixed generator: a reproducible report
    # Only the seeds both have count.
    assert paired_bootstrap({0: a[0], 1: a[1]}, b, reps=50)["seeds"] == [0, 1]
    assert paired_bootstrap({5: a[0]}, b) is None


def _bootstrap_by_hand(a, b, scenes, reps=1000, seed=0):
    """The replicates written out: per replicate the seeds, then per scene the pedestrians,
    drawn with replacement from one generator in that order (100 replicates a chunk)."""
    seeds = sorted(set(a) & set(b))
    rng = np.random.default_rng(seed)
    stats = []
    for lo in range(0, reps, 100):
        m = min(100, reps - lo)
        sw = rng.integers(0, len(seeds), size=(m, len(seeds)))
        draws = {sc: rng.integers(0, len(a[seeds[0]][sc]), size=(m, len(a[seeds[0]][sc])))
                 for sc in scenes}
        for r in range(m):
            stats.append(np.mean([np.mean([np.mean((a[seeds[j]][sc] - b[seeds[j]][sc])[
                draws[sc][r]]) for j in sw[r]]) for sc in scenes]))
    return np.quantile(stats, 0.025), np.quantile(stats, 0.975)


def test_comparisons_of_the_same_sizes_share_the_draws_and_match_them_by_hand():
    from kagt_repro import claims

    rng = np.random.default_rng(7)
    sizes = {"eth": 5, "hotel": 9}

    def runs(shift):
        return {s: {sc: rng.normal(shift, 1.0, n) for sc, n in sizes.items()} for s in range(3)}

    a, b, c = runs(0.0), runs(0.3), runs(-0.2)
    claims._draws.cache_clear()
    ab = paired_bootstrap(a, b, scenes=list(sizes), reps=300)
    ac = paired_bootstrap(a, c, scenes=list(sizes), reps=300)
    assert claims._draws.cache_info().hits == 1  # the second comparison reused the draws
    for got, other in ((ab, b), (ac, c)):
        lo, hi = _bootstrap_by_hand(a, other, list(sizes), reps=300)
        np.testing.assert_allclose([got["lo"], got["hi"]], [lo, hi], rtol=1e-12, atol=1e-12)
    claims._draws.cache_clear()
    assert paired_bootstrap(a, c, scenes=list(sizes), reps=300) == ac


def test_pairing_removes_pedestrian_spread_but_seed_disagreement_stays():
    rng = np.random.default_rng(3)
    b = _runs(lambda s, sc, x: x, rng=rng)
    # A small, steady gain on every pedestrian: far below the pedestrians' own spread, but
    # paired it is clear.
    a = {s: {sc: v - 0.02 + rng.normal(0, 0.005, v.shape) for sc, v in d.items()}
         for s, d in b.items()}
    assert verdict(paired_bootstrap(a, b, reps=500)) == "holds"
    # Seeds that disagree (one much better, one much worse): the interval spans zero.
    shift = {0: -0.3, 1: 0.3, 2: 0.01}
    c = {s: {sc: v + shift[s] for sc, v in d.items()} for s, d in b.items()}
    ci = paired_bootstrap(c, b, reps=500)
    assert ci["lo"] < 0 < ci["hi"] and verdict(ci) == "cannot tell at this many seeds"
    # One seed's interval is over pedestrians only: the gain that holds over three seeds
    # gives no verdict from seed 0 alone, though its interval is below zero.
    one = paired_bootstrap({0: a[0]}, {0: b[0]}, reps=500)
    assert one["hi"] < 0 and verdict(one) == "cannot tell at this many seeds"


def test_per_ped_file_averages_to_the_committed_result(tmp_path):
    src = REPO / "results" / "runs" / "eth-base-a0-s0"
    dst = tmp_path / src.name
    dst.mkdir()
    for f in ("best.npz", "config.json", "result.json", "best.json"):
        shutil.copy(src / f, dst / f)
    got = add_per_ped(dst)
    res = json.loads((dst / "result.json").read_text())
    pp = load_per_ped(dst)
    assert got["n"] == res["n_peds"] == len(pp["ade"])
    assert abs(pp["ade"].mean() - res["ade"]) < 1e-5 and abs(pp["fde"].mean() - res["fde"]) < 1e-5
    if (src / PER_PED).is_file():  # the committed file is the same evaluation, up to the
        # float32 rounding of another instruction set: at most 2.0e-6 m measured over four
        # (scripts/isa_spread.py, results/isa_spread.json), bound 1e-5 (docs/decisions.md)
        for k in ("ade", "fde"):
            np.testing.assert_allclose(pp[k], load_per_ped(src)[k], rtol=0, atol=1e-5)
    # A result.json that the weights do not reproduce is refused, and nothing is written.
    (dst / PER_PED).unlink()
    res["ade"] += 0.01
    (dst / "result.json").write_text(json.dumps(res))
    with pytest.raises(ValueError, match="re-export the run"):
        add_per_ped(dst)
    assert load_per_ped(dst) is None


def test_every_committed_run_of_the_tables_has_its_per_pedestrian_errors():
    """The claims are bootstrapped from ``per_ped.npz``: a committed run of the study or of
    the chosen reading without one would silently drop out of them ("not measurable yet").
    Each file has the run's pedestrian count and averages to its committed ADE / FDE."""
    from kagt_repro.aggregate import load

    data = load(REPO / "results")
    runs = [r for by_scene in data["runs"].values() for seeds in by_scene.values()
            for r in seeds.values()]
    assert len(runs) > 100
    for r in runs:
        pp = load_per_ped(REPO / "results" / "runs" / r["name"])
        assert pp is not None, f"{r['name']}: no {PER_PED} (python bin/study.py --per-ped)"
        assert len(pp["ade"]) == r["result"]["n_peds"], r["name"]
        assert abs(pp["ade"].mean() - r["result"]["ade"]) < 1e-5, r["name"]
        assert abs(pp["fde"].mean() - r["result"]["fde"]) < 1e-5, r["name"]


def test_the_mmd_claim_compares_alpha_03_with_alpha_0_of_the_same_reading(tmp_path):
    """The claim the paper's Table 3 cannot make (it has no KAGT without the MMD term): the
    alpha-0.3 runs against the alpha-0 runs of the same reading, paired by seed."""
    from kagt_repro.aggregate import chosen_key
    from kagt_repro.claims import judge

    rng = np.random.default_rng(4)
    base = {sc: rng.uniform(0.2, 1.5, SIZES[sc]) for sc in SCENES}
    runs: dict = {}
    for cfg, gap in (("st_graph-a0.3", -0.05), ("st_graph-a0", 0.0)):
        key = chosen_key(cfg)
        for seed in (0, 1):
            for sc in SCENES:
                name = f"{sc}-{cfg}-s{seed}-x"
                (tmp_path / "runs" / name).mkdir(parents=True)
                err = base[sc] + gap + rng.normal(0, 0.002, SIZES[sc])
                np.savez(tmp_path / "runs" / name / PER_PED, ade=err, fde=2 * err)
                runs.setdefault(key, {}).setdefault(sc, {})[seed] = {"name": name}
    got = {c["claim"]: c for c in judge({"root": str(tmp_path), "runs": runs}, "rb")}
    row = got["mmd_helps"]["rows"][0]
    assert (row["a"], row["b"]) == ("st_graph-a0.3", "st_graph-a0")
    assert row["ci"]["ade"]["seeds"] == [0, 1]
    assert row["ci"]["ade"]["diff"] == pytest.approx(-0.05, abs=0.002)
    assert got["mmd_helps"]["verdict"] == "holds"
    assert got["kagt_beats_base"]["verdict"] == "not measurable yet"  # no Base runs given
