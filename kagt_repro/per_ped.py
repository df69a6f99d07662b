"""Per-pedestrian error files of the committed runs and the paired claims over them (split out
of ``kagt_repro.forecaster``, which screens the candidates and renders docs/forecaster.md).

- ``add_set_per_ped``: a run's learned set's per-pedestrian best-of-20 test errors
  (``sample_set_per_ped.npz``, beside the run's ``per_ped.npz`` of KAGT's own sampler);
- ``SCV_PER_PED`` / ``FAN_PER_PED``: sampled CV's and the CV fan's, committed so that
  rendering the docs evaluates nothing;
- ``judge`` / ``claims``: the paired bootstrap of docs/RESULTS.md over seeds and pedestrians.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from kagt_jax.config import DataConfig, run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import (
    CVFan,
    SampledCV,
    SampleSetSource,
    evaluate_split,
    scene_key,
)
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import SET_JSON, load_sample_set
from kagt_repro.claims import paired_bootstrap, verdict
from kagt_repro.forecaster import ALL_SCENES, RESULTS, SCREEN_SEEDS, folder_of

SET_PER_PED = "sample_set_per_ped.npz"


def add_set_per_ped(folder, data_root=None) -> Path:
    """Write ``<folder>/sample_set_per_ped.npz``: each test pedestrian's best-of-20 ADE / FDE
    of the run's learned sample set (the arrays ``sample_set.json``'s test numbers average;
    checked), for the paired bootstrap of ``claims``."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    src = SampleSetSource((cfg.model, variables), load_sample_set(folder))
    want = json.loads((folder / SET_JSON).read_text())["test"]["ade"]
    return write_set_per_ped(src, cfg, folder / SET_PER_PED, want,
                             f"{folder}: the set's", "sample_set.json", data_root)


def write_set_per_ped(src, cfg, path, want_ade: float, what: str, said_by: str,
                      data_root=None) -> Path:
    """Write ``path``: each test pedestrian's best-of-20 ADE / FDE (float32) of the sample
    source ``src`` on ``cfg``'s scene, after checking that the ADEs average to ``want_ade``
    (what ``said_by`` reports, to 1e-5 m); ``what`` names the source in the error."""
    data_cfg = run_data_config(cfg)
    split = load_split(cfg.scene, "test", data_cfg, data_root)
    out = evaluate_split(src, split, 20, scene_key(0, cfg.scene), data_cfg, scene=cfg.scene,
                         metrics=())
    if abs(out["ade"].mean() - want_ade) > 1e-5:
        raise ValueError(f"{what} per-pedestrian ADE averages to {out['ade'].mean():.6f}, "
                         f"{said_by} says {want_ade:.6f}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, ade=out["ade"].astype(np.float32),
                            fde=out["fde"].astype(np.float32))
    return path


# The baselines' per-pedestrian errors on the test scenes, committed so that rendering the
# docs evaluates nothing (``write_baseline_per_ped``; tests/repro/test_forecaster.py checks
# one scene of each against a fresh evaluation)
SCV_PER_PED = RESULTS / "baselines" / "scv_per_ped.npz"
FAN_PER_PED = RESULTS / "baselines" / "fan_per_ped.npz"


def _stored_or_evaluated(path: Path, scene: str, evaluated, data_root=None) -> dict:
    """``{"ade", "fde"}`` of ``scene`` from the committed ``path`` on the default data, else
    ``evaluated(scene, data_root)``."""
    if data_root is None and path.is_file():
        with np.load(path) as z:
            if f"{scene}/ade" in z.files:
                return {k: z[f"{scene}/{k}"] for k in ("ade", "fde")}
    return evaluated(scene, data_root)


@functools.cache  # the report's two claim sections ask for the same draws
def _scv_per_ped(scene: str, data_root=None) -> dict:
    """Sampled CV's per-pedestrian best-of-20 ADE / FDE on a test scene (the stored spreads,
    sampling seed 0: the committed baseline evaluation's draw, with its random streams):
    ``SCV_PER_PED``'s on the default data, else evaluated."""
    return _stored_or_evaluated(SCV_PER_PED, scene, scv_per_ped_evaluated, data_root)


def scv_per_ped_evaluated(scene: str, data_root=None) -> dict:
    """``_scv_per_ped`` evaluated (what ``SCV_PER_PED`` holds)."""
    mc = json.loads((RESULTS / "baselines" / "mc.json").read_text())
    sp = mc["scv_spreads"][scene]
    split = load_split(scene, "test", DataConfig(), data_root)
    out = evaluate_split(SampledCV((sp["heading_sd"], sp["speed_sd"])), split, 20,
                         scene_key(0, scene, mc.get("streams", 1)), DataConfig(), scene=scene,
                         metrics=())
    return {"ade": out["ade"], "fde": out["fde"]}


def _fan_per_ped(scene: str, data_root=None) -> dict:
    """The CV fan's per-pedestrian best-of-20 ADE / FDE on a test scene: ``FAN_PER_PED``'s
    on the default data, else evaluated."""
    return _stored_or_evaluated(FAN_PER_PED, scene, fan_per_ped_evaluated, data_root)


def fan_per_ped_evaluated(scene: str, data_root=None) -> dict:
    """``_fan_per_ped`` evaluated: the fan's headings and speed steps chosen on the scene's
    val split (``results/baselines/fan.json``); deterministic."""
    spreads = json.loads((RESULTS / "baselines" / "fan.json").read_text())["fan_spreads"]
    split = load_split(scene, "test", DataConfig(), data_root)
    out = evaluate_split(CVFan({scene: tuple(spreads[scene])}), split, 20, None, DataConfig(),
                         scene=scene, metrics=())
    return {"ade": out["ade"], "fde": out["fde"]}


def write_baseline_per_ped(which: str = "scv") -> Path:
    """Write ``SCV_PER_PED`` (``which="scv"``) or ``FAN_PER_PED`` (``"fan"``): every test
    scene, evaluated."""
    path, evaluated = {"scv": (SCV_PER_PED, scv_per_ped_evaluated),
                       "fan": (FAN_PER_PED, fan_per_ped_evaluated)}[which]
    arrs = {f"{sc}/{k}": v for sc in ALL_SCENES for k, v in evaluated(sc).items()}
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrs)
    return Path(path)


def per_ped_files(backbone: str, file: str, seeds, root=RESULTS / "runs") -> dict:
    """``{seed: {scene: {"ade", "fde"}}}`` (float64) from each run's ``file`` (``per_ped.npz``
    or ``SET_PER_PED``), for the seeds that have it on all five scenes."""
    out = {}
    for sd in seeds:
        arrs = {}
        for sc in ALL_SCENES:
            f = folder_of(backbone, sc, sd, root) / file
            if not f.is_file():
                break
            with np.load(f) as z:
                arrs[sc] = {k: z[k].astype(np.float64) for k in ("ade", "fde")}
        else:
            out[sd] = arrs
    return out


def scv_per_seed(seeds, data_root=None) -> dict:
    """Sampled CV's per-pedestrian errors beside every seed (it has no training seed: its
    one draw stands beside each)."""
    one = {sc: _scv_per_ped(sc, data_root) for sc in ALL_SCENES}
    return {sd: one for sd in seeds}


def fan_per_seed(seeds, data_root=None) -> dict:
    """The CV fan's per-pedestrian errors beside every seed (it is deterministic)."""
    one = {sc: _fan_per_ped(sc, data_root) for sc in ALL_SCENES}
    return {sd: one for sd in seeds}


def judge(comparisons) -> list[dict]:
    """``[(claim, a, b)]`` -> ``[{"claim", "ade": ci, "fde": ci, "verdict"}]``: the paired
    bootstrap of ``a - b`` over the five scenes (comparisons without a common seed left
    out)."""
    out = []
    for name, a, b in comparisons:
        ci = paired_bootstrap(a, b, scenes=ALL_SCENES)
        if ci is not None:
            out.append({"claim": name, "ade": ci["ade"], "fde": ci["fde"],
                        "verdict": verdict(ci["ade"])})
    return out


def claims(root=RESULTS / "runs", seeds=SCREEN_SEEDS, data_root=None) -> list[dict]:
    """The forecaster's claims with the paired bootstrap of docs/RESULTS.md (seeds and
    pedestrians resampled): the learned set minus KAGT rb (both per run), the set minus
    sampled CV and KAGT rb minus sampled CV. ``[{"claim", "ade": ci, "fde": ci,
    "verdict"}]``."""
    sets = per_ped_files("rb", SET_PER_PED, seeds, root)
    kagt = per_ped_files("rb", "per_ped.npz", seeds, root)
    scv = scv_per_seed(seeds, data_root)
    return judge((("the learned set beats KAGT rb", sets, kagt),
                  ("the learned set beats sampled CV", sets, scv),
                  ("KAGT rb beats sampled CV", kagt, scv)))
