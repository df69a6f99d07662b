"""Evaluation sources: what ``evaluate`` scores, assembled from run folders and flags.

A source is a baseline name, a ``SampledCV`` or a callable ``scene -> (ModelConfig,
variables) | None`` (``kagt_jax.evaluation.evaluate``). ``run_sources`` groups run folders
into table rows.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from kagt_jax.config import REPO_ROOT, SCENES, Config
from kagt_jax.data import DataError, load_split
from kagt_jax.evaluation.evaluate import (
    Calibrated,
    CVFan,
    SampledCV,
    SampleSetSource,
    tune_cv_fan,
    tune_sampled_cv,
)
from kagt_jax.model.sample_set import SetConfig
from kagt_jax.model.weights import RELEASED, WeightsError, released_source
from kagt_jax.names import RunName
from kagt_jax.pretrained import (  # noqa: F401 (re-exported)
    ALIASES,
    ALL,
    ALL_SCENE,
    PRETRAINED,
    STUDY_SEEDS,
)
from kagt_jax.training.rundir import RunDir, load_run_variables
from kagt_jax.training.sample_set import SET_JSON, load_sample_set


def run_name(cfg: Config) -> str:
    """The row name of a run in the tables: ``<variant>-a<alpha>-s<seed>`` (scene-free)."""
    return RunName.of(cfg).row



def run_sources(paths, scenes=None) -> dict:
    """Group run folders into table rows: ``{name: scene -> (ModelConfig, variables) | None}``.

    Runs of the same variant, alpha and seed on different scenes share one row; a second run
    of a row on a scene it already has gets its own row, named after its folder. An ETH/UCY
    scene is covered only by a run of that scene (leave-one-out: the others trained on it);
    any other scene (own data, ``--files``) by every run. When ``scenes`` includes such a
    scene, each run folder is its own row, named after the folder.
    """
    own_data = any(s not in SCENES for s in (scenes or ()))
    rows: dict[str, dict] = {}
    for p in paths:
        cfg = RunDir(p).read_config()
        name = Path(p).resolve().name if own_data else run_name(cfg)
        if cfg.scene in rows.get(name, {}):  # two runs of one row on one scene: use folders
            name = Path(p).resolve().name
        rows.setdefault(name, {})[cfg.scene] = Path(p)

    def source(by_scene):
        cache = {}

        def get(scene):
            path = by_scene.get(scene)
            if path is None and scene not in SCENES and len(by_scene) == 1:
                path = next(iter(by_scene.values()))
            if path is None:
                return None
            if path not in cache:
                cfg, variables = load_run_variables(path)
                cache[path] = (cfg.model, variables)
            return cache[path]

        return get

    return {name: source(by_scene) for name, by_scene in rows.items()}


# The named models and the stored sampled-CV spreads ship with the package (an installed
# wheel has no results/): copies of the committed runs that validation picks, made by
# ``python scripts/bundle_pretrained.py`` (tests/lib/test_pretrained.py checks they are current).
BUNDLED = Path(__file__).resolve().parent.parent / "assets" / "pretrained"
STORED_SCV = BUNDLED / "scv.json"


def stored_scv_spreads(scenes, samples: int, seed: int, path=STORED_SCV) -> dict | None:
    """``{scene: (heading sd, speed sd)}`` as chosen on the val splits and committed with the
    baselines (``results/baselines/mc.json``, ``bin/study.py --baselines``; the package's
    copy of its spreads, ``STORED_SCV``), when it has
    every scene and was chosen with the same ``samples`` and ``seed``; else None."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    got = d.get("scv_spreads") or {}
    if d.get("samples") != samples or d.get("seed") != seed or any(s not in got
                                                                   for s in scenes):
        return None
    return {s: (float(got[s]["heading_sd"]), float(got[s]["speed_sd"])) for s in scenes}


def _chosen_on_val(kind: str, cls, splits, root, spreads, tune, describe):
    """``cls(spreads)`` when given (one pair, or ``{scene: pair}``), else per scene of
    ``splits`` the pair ``tune(val split)`` chooses; ``describe(scene, t)`` logs a choice."""
    if isinstance(spreads, dict):
        return cls(dict(spreads))
    if spreads is not None:
        return cls(tuple(spreads))
    if root is None:
        raise DataError(f"--baselines {kind} chooses its spreads on a val split, and --files "
                        f"has none: give --{kind}-spreads H,S")
    chosen = {}
    for scene in splits:
        pair, t = tune(scene)
        chosen[scene] = pair
        describe(scene, t)
    return cls(chosen)


def sampled_cv_source(splits, samples: int, seed: int, data_cfg, root, spreads=None,
                      log=None) -> SampledCV:
    """The sampled-CV source for ``splits``: ``spreads`` (heading sd, speed sd) for every
    scene, or ``{scene: spreads}``, or per scene the grid point best on that scene's val
    split under ``root`` (a ``DataError`` when there is no root, e.g. loose ``--files``)."""
    def tune(scene):
        t = tune_sampled_cv(load_split(scene, "val", data_cfg, root), samples, seed, data_cfg)
        return (t["heading_sd"], t["speed_sd"]), t

    def describe(scene, t):
        if log:
            log(f"scv {scene}: heading sd {t['heading_sd']:g} rad, speed sd "
                f"{t['speed_sd']:g} (val best-of-{samples} ADE {t['ade']:.4f})")

    return _chosen_on_val("scv", SampledCV, splits, root, spreads, tune, describe)


def cv_fan_source(splits, samples: int, data_cfg, root, spreads=None, log=None) -> CVFan:
    """The CV fan for ``splits``: ``spreads`` (heading max, speed step) for every scene, or
    ``{scene: spreads}``, or per scene the grid point best on that scene's val split."""
    def tune(scene):
        t = tune_cv_fan(load_split(scene, "val", data_cfg, root), samples, data_cfg)
        return (t["heading_max"], t["speed_step"]), t

    def describe(scene, t):
        if log:
            log(f"fan {scene}: headings +-{t['heading_max']:g} rad, speed step "
                f"{t['speed_step']:g} (val best-of-{samples} ADE {t['ade']:.4f}, FDE "
                f"{t['fde']:.4f})")

    return _chosen_on_val("fan", CVFan, splits, root, spreads, tune, describe)


# Named pretrained models: the committed runs of results/runs/, picked per scene as the
# released Social-STGCNN weights are (leave-one-out: a scene's model never trained on it),
# the seed chosen by best validation NLL (best.json), never by a test number.
RESULTS_RUNS = REPO_ROOT / "results" / "runs"
_NOTED: set[str] = set()


def parse_pretrained(spec: str) -> tuple[str, str | None] | None:
    """``"kagt"`` -> ``("kagt", None)``, ``"kagt:zara1"`` -> ``("kagt", "zara1")``; None when
    ``spec`` names no pretrained model. An old name (``ALIASES``) gives its new one, with a
    notice on stderr."""
    name, _, scene = spec.partition(":")
    if name in ALIASES:
        if name not in _NOTED:
            _NOTED.add(name)
            print(f"note: {name} is now called {ALIASES[name]} (the same runs)",
                  file=sys.stderr)
        name = ALIASES[name]
    return (name, scene or None) if name in PRETRAINED else None


def pretrained_run(name: str, scene: str, root=BUNDLED) -> Path:
    """The committed run of pretrained model ``name`` that held out ``scene``: among its
    study seeds (``STUDY_SEEDS``) under ``root``, the one with the lowest best validation NLL.
    The default root is the package's bundle, which holds exactly those picks from
    ``results/runs`` (``RESULTS_RUNS``), so a checkout and an installed wheel agree. A model
    with a learned sample set (``kagt_plus``) ranks its runs by the set's validation
    best-of-20 ADE instead."""
    e = PRETRAINED[name]
    tag, folder = e.tag, scene
    if scene == ALL:
        tag, folder = e.params.get("all_tag"), ALL_SCENE
        if tag is None:
            have = [n for n in PRETRAINED if PRETRAINED[n].params.get("all_tag")]
            raise WeightsError(f"{name!r} has no all-scenes model ({name}:all); those that do: "
                               f"{', '.join(f'{n}:all' for n in have) or 'none'}")
    found = []
    for f in sorted(Path(root).glob(f"{folder}-{e.variant}-a{e.alpha:g}-s*")):
        rn = RunName.parse(f.name)
        if rn is None or rn.tag != tag or rn.seed not in STUDY_SEEDS \
                or not (f / "best.json").is_file():
            continue
        if e.sample_set:
            if (f / SET_JSON).is_file():
                found.append((json.loads((f / SET_JSON).read_text())["val_ade"], rn.seed, f))
            continue
        found.append((json.loads((f / "best.json").read_text())["val_loss"], rn.seed, f))
    if not found:
        raise WeightsError(f"no committed run of {name!r} held out scene {scene!r} under "
                           f"{root} (pretrained models exist for {', '.join(SCENES)}); name "
                           f"one for any data: --weights {name}:SCENE")
    return min(found)[2]


def pretrained_sample_set(name: str, run) -> tuple[dict, SetConfig] | None:
    """The learned set of pretrained model ``name``'s run ``run`` as the model uses it
    (paired across pedestrians where its entry says so); None for a model without one."""
    e = PRETRAINED[name]
    if not e.sample_set:
        return None
    set_vars, set_cfg = load_sample_set(run)
    return set_vars, dataclasses.replace(set_cfg, assign=e.paired)


def pretrained_source(spec: str, root=BUNDLED):
    """``(row name, source)`` for ``--weights kagt`` (each ETH/UCY scene with the run that
    held it out) or ``--weights kagt:SCENE`` (that one run for any data)."""
    name, fixed = parse_pretrained(spec)
    with_set = PRETRAINED[name].sample_set
    if fixed == ALL:
        pretrained_run(name, ALL, root)  # a name without one fails here, before any work
        print(f"note: {spec} was trained on the training files of all five ETH/UCY scenes: on "
              "an ETH/UCY test file it scores data it has seen (parts of the same "
              "recordings); use NAME:SCENE there", file=sys.stderr)
    cache: dict = {}

    def load(scene):  # -> ((ModelConfig, variables), its learned set or None), read once
        which = fixed or scene
        if which not in cache:
            run = pretrained_run(name, which, root)
            cfg, variables = load_run_variables(run)
            cache[which] = ((cfg.model, variables), pretrained_sample_set(name, run))
        return cache[which]

    source = lambda scene: load(scene)[0]
    if with_set:
        return spec, SampleSetSource(source, lambda scene: load(scene)[1])
    return spec, source


CALIBRATED_JSON = "calibrated.json"  # a bundled run's calibration choices (no test numbers)


def calibration_of(run: Path) -> dict | None:
    """A run folder's calibration choices ``{sampler: {"sampler", "tau", "coherence", ...}}``
    (``result.json``'s ``"calibrated"``, or the bundle's ``calibrated.json``); None if none."""
    run = Path(run)
    if (run / CALIBRATED_JSON).is_file():
        return json.loads((run / CALIBRATED_JSON).read_text())
    if (run / "result.json").is_file():
        return json.loads((run / "result.json").read_text()).get("calibrated")
    return None


def calibrated_source(spec: str, sampler: str, root=BUNDLED):
    """``(row name, Calibrated source)``: pretrained model ``spec`` scored with each scene's
    run's own sampling, chosen on its val split (``kagt_jax.evaluation.calibration``;
    ``sampler`` "mc" or "coherent"). A run without a calibration is a ``WeightsError``."""
    name, fixed = parse_pretrained(spec)
    _, source = pretrained_source(spec, root)
    choice = {}
    for scene in ([fixed] if fixed else SCENES):
        cal = calibration_of(pretrained_run(name, scene, root)) or {}
        if sampler not in cal:
            raise WeightsError(f"{spec}: the run serving {scene} has no {sampler} calibration "
                               "(python bin/forecast.py --calibrate)")
        choice[scene] = cal[sampler]
    if fixed:
        choice = choice[fixed]
    return f"{spec} (calibrated {sampler})", Calibrated(source, choice)


def weights_source(spec: str, weights_dir=None):
    """``--weights SPEC``: a pretrained model name (``PRETRAINED``) or the released
    Social-STGCNN weights (``social-stgcnn[:SCENE]``)."""
    if parse_pretrained(spec) is not None:
        return pretrained_source(spec)
    if spec.partition(":")[0] != RELEASED:
        raise WeightsError(f"--weights {spec!r}: expected {RELEASED}[:SCENE] (the released "
                           f"weights) or a model trained here: {', '.join(PRETRAINED)} "
                           "(NAME[:SCENE])")
    return released_source(spec, weights_dir)
