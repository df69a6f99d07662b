"""Committed results: a finished run as a small folder that outlives the machine.

``results/runs/<scene>-<variant>-a<alpha>-s<seed>[-<tag>]/`` holds

* ``config.json``, ``metrics.jsonl``, ``best.json``: copied from the run folder;
* ``best.npz``: the best checkpoint's variables, one array per leaf, keyed
  ``params/<module path>`` and ``batch_stats/<module path>`` (a few tens of kB);
* ``result.json``: the test numbers of that checkpoint on the run's scene: per-agent and
  joint best-of-K ADE/FDE, the K = 1 mean trajectory, Var(ADE)/Var(FDE), the sampling seed
  and K, and the machine and commit that made them; for a run with
  ``train.also_recompute``, under ``"recompute"`` the same for the checkpoint selected by
  validation NLL under recomputed BatchNorm statistics (``best_recompute.npz``).

* ``per_ped.npz`` (``add_per_ped``): each test pedestrian's per-agent best-of-K ``ade`` and
  ``fde`` (float32, in the evaluation's order, the same for every run of a scene), so claims
  can be tested paired over pedestrians (``kagt_repro.claims``).

``bin/eval.py --run <folder>`` evaluates such a folder (no orbax checkpoint needed) and, with
the same K and seed, reproduces its ``result.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from kagt_jax.config import SCENES, Config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import (
    DEFAULT_KDE_SAMPLES,
    SampledCV,
    evaluate,
    evaluate_split,
    run_data_config,
    scene_key,
    tune_sampled_cv,
)
from kagt_jax.evaluation.health import run_health
from kagt_jax.evaluation.metrics import METRICS
from kagt_jax.model.rng import STREAMS_VERSION
from kagt_jax.model.sampling import SAMPLERS
from kagt_jax.model.weights import released_source
from kagt_jax.names import RunName
from kagt_jax.provenance import loaded_commit, provenance  # noqa: F401 (re-exported)
from kagt_jax.training.queue import best_vals, run_queue, status, status_table
from kagt_jax.training.rundir import RunDir, load_run_variables
from kagt_jax.training.variables import load_variables_npz, save_variables_npz

RESULT_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde", "var_ade",
               "var_fde", "nll", *METRICS)
# The field metrics (issue 21) of result.json, also added to runs exported before them
# (``add_field_metrics``): METRICS, KDE-NLL from its own draw, TrajNet++ categories.
FIELD_KEYS = (*METRICS, "kde_nll")
CATEGORY_KEYS = ("n_peds", "ade", "fde", "mean_ade", "mean_fde", "nll", *FIELD_KEYS)
# The other samplers of every result.json (the mc numbers are the top-level keys), with the
# coherence chosen on the validation splits (docs/decisions.md, "Samplers and baselines").
OTHER_SAMPLERS = {name: dict(e.result_kwargs) for name, e in SAMPLERS.items()
                  if e.result_kwargs is not None}
SAMPLER_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "var_ade", "var_fde")


def run_folder_name(cfg: Config, tag: str | None = None) -> str:
    return str(RunName.of(cfg, tag))


def score_on_test(cfg: Config, variables: dict, samples: int = 20, seed: int = 0,
                  data_root=None) -> dict:
    """The run's test numbers on its own scene (see the module docstring)."""
    # Evaluation as bin/eval.py does it (the default data config), so that the same K and
    # seed give the same numbers there.
    data_cfg = run_data_config(cfg)
    src = {"run": lambda scene: (cfg.model, variables) if scene == cfg.scene else None}
    splits = {cfg.scene: load_split(cfg.scene, "test", data_cfg, data_root)}
    res = evaluate(src, samples=samples, seed=seed, data_cfg=data_cfg, splits=splits,
                   kde_samples=DEFAULT_KDE_SAMPLES, by_category=True)
    s = res["models"]["run"]["scenes"][cfg.scene]
    out = {k: float(s[k]) for k in RESULT_KEYS}
    out.update(_field(res, cfg.scene))
    out.update({"scene": cfg.scene, "samples": samples, "seed": seed,
                "streams": STREAMS_VERSION, "split": "test",
                "n_peds": int(s["n_peds"]), "sampler": "mc", "samplers": {}})
    for name, kw in OTHER_SAMPLERS.items():
        r = evaluate(src, samples=samples, seed=seed, data_cfg=data_cfg, splits=splits,
                     sampler=name, **kw)
        o = r["models"]["run"]["scenes"][cfg.scene]
        out["samplers"][name] = {**{k: float(o[k]) for k in SAMPLER_KEYS}, **kw}
    return out


def _field(res: dict, scene: str, model: str = "run") -> dict:
    """The field metrics of one model and scene of an ``evaluate`` result."""
    m = res["models"][model]
    out = {k: float(m["scenes"][scene][k]) for k in FIELD_KEYS}
    out["kde_samples"] = res["kde_samples"]
    out["categories"] = {c: {k: float(v[k]) for k in CATEGORY_KEYS}
                         for c, v in m["categories"][scene].items()}
    return out


def add_field_metrics(folder, samples: int = 20, seed: int = 0, data_root=None) -> dict:
    """Add the field metrics (``FIELD_KEYS``, ``kde_samples``, ``categories``) to a results
    folder's ``result.json`` from its own ``best.npz``, with the sampling seed and K its
    numbers were made with; every other key is left as it was (the best-of-K numbers are
    checked to come out the same). Returns what was added."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    result = json.loads((folder / "result.json").read_text())
    samples, seed = result.get("samples", samples), result.get("seed", seed)
    data_cfg = run_data_config(cfg)
    splits = {cfg.scene: load_split(cfg.scene, "test", data_cfg, data_root)}
    res = evaluate({"run": lambda scene: (cfg.model, variables)}, samples=samples, seed=seed,
                   data_cfg=data_cfg, splits=splits, kde_samples=DEFAULT_KDE_SAMPLES,
                   by_category=True, streams=result.get("streams", 1))
    got = res["models"]["run"]["scenes"][cfg.scene]
    _check_reproduces(folder, {k: got[k] for k in ("ade", "fde")}, result, "re-evaluates to")
    added = _field(res, cfg.scene)
    added["field_metrics_commit"] = loaded_commit()  # the code that added them
    result.update(added)
    (folder / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return added


def _check_reproduces(folder, got: dict, result: dict, what: str) -> None:
    """A ``ValueError`` unless each of ``got`` equals ``result.json``'s to float32 rounding."""
    for k, v in got.items():
        if abs(v - result[k]) > max(1e-6, 1e-5 * abs(result[k])):
            raise ValueError(f"{folder}: {k} {what} {v:.6f}, result.json says "
                             f"{result[k]:.6f}; re-export the run (reevaluate) first")


PER_PED = "per_ped.npz"


def add_per_ped(folder, data_root=None) -> dict:
    """Write ``<folder>/per_ped.npz``: each test pedestrian's best-of-K ADE and FDE of the
    folder's ``best.npz``, with the K and sampling seed of its ``result.json`` (whose ADE/FDE
    they must average to, else a ``ValueError``). Returns ``{"n", "ade", "fde"}``."""
    folder = Path(folder)
    cfg, variables = load_run_variables(folder)
    result = json.loads((folder / "result.json").read_text())
    data_cfg = run_data_config(cfg)
    split = load_split(cfg.scene, "test", data_cfg, data_root)
    out = evaluate_split((cfg.model, variables), split, result.get("samples", 20),
                         scene_key(result.get("seed", 0), cfg.scene,
                                   result.get("streams", 1)), data_cfg,
                         scene=cfg.scene, metrics=())
    got = {k: out[k].astype(np.float32) for k in ("ade", "fde")}
    _check_reproduces(folder, {k: float(out[k].mean()) for k in ("ade", "fde")}, result,
                      "per pedestrian averages")
    with open(folder / PER_PED, "wb") as f:
        np.savez_compressed(f, **got)
    return {"n": len(got["ade"]), **{k: float(v.mean()) for k, v in got.items()}}


def load_per_ped(folder) -> dict[str, np.ndarray] | None:
    """``{"ade", "fde"}`` of a results folder's ``per_ped.npz`` (None when it has none)."""
    p = Path(folder) / PER_PED
    if not p.is_file():
        return None
    with np.load(p) as z:
        return {k: z[k] for k in ("ade", "fde")}


def reevaluate(folder, samples: int = 20, seed: int = 0, data_root=None) -> Path:
    """Rewrite a results folder's ``result.json`` from its own ``best.npz`` (after a change
    to evaluation); the tag (a name suffix) is kept."""
    folder = Path(folder).resolve()
    cfg = RunDir(folder).read_config()
    base = run_folder_name(cfg)
    tag = folder.name[len(base) + 1:] if folder.name.startswith(base + "-") else None
    return export_run(folder, folder.parent, tag, samples, seed, data_root)


def export_run(run_dir, out_root="results/runs", tag: str | None = None, samples: int = 20,
               seed: int = 0, data_root=None, extra: dict | None = None) -> Path:
    """Copy a finished run's small files, its best variables and its test result to
    ``out_root/<name>``; returns that folder. ``extra`` is merged into ``result.json``."""
    run = RunDir(run_dir)
    cfg, variables = load_run_variables(run.path)
    dest = Path(out_root) / run_folder_name(cfg, tag)
    dest.mkdir(parents=True, exist_ok=True)
    if dest.resolve() != run.path:  # else: re-evaluating a results folder in place
        for f in ("config.json", "metrics.jsonl", "best.json"):
            shutil.copyfile(run.path / f, dest / f)
        if (run.path / "format.json").is_file():  # the trained config, checked on load
            shutil.copyfile(run.path / "format.json", dest / "format.json")
        save_variables_npz(dest / "best.npz", variables)
    result = score_on_test(cfg, variables, samples, seed, data_root)
    result.update(run_health(cfg, variables, data_root, samples, seed))
    result.update(provenance())
    result["best"] = run.read_best()
    re = run.path / "best_recompute.npz"
    if re.is_file():  # train.also_recompute: the checkpoint that criterion selects
        if dest.resolve() != run.path:
            shutil.copyfile(re, dest / "best_recompute.npz")
        v_re = load_variables_npz(re, variables)
        hist = [json.loads(x) for x in (run.path / "metrics.jsonl").read_text().splitlines()
                if x.strip()]
        b = min(hist, key=lambda h: h.get("val_loss_recompute", float("inf")))
        result["recompute"] = score_on_test(cfg, v_re, samples, seed, data_root)
        result["recompute"]["best"] = {"epoch": b["epoch"],
                                       "val_loss": b.get("val_loss_recompute")}
    if extra:
        result.update(extra)
    (dest / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return dest


def write_baselines(out_dir, samples: int = 20, seed: int = 0) -> list[Path]:
    """``results/baselines/<sampler>.json``: the released weights and the baselines."""
    tuned = {s: tune_sampled_cv(load_split(s, "val"), samples, seed) for s in SCENES}
    splits = {s: load_split(s, "test") for s in SCENES}
    name, released = released_source("social-stgcnn")
    sources = {name: released, "linear": "linear", "cv": "cv",
               "scv": SampledCV({s: (t["heading_sd"], t["speed_sd"]) for s, t in tuned.items()})}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for sampler, kw in {"mc": {}, **OTHER_SAMPLERS}.items():
        field = {"kde_samples": DEFAULT_KDE_SAMPLES, "by_category": True} if sampler == "mc" \
            else {}
        res = evaluate(sources, samples=samples, seed=seed, splits=splits, sampler=sampler,
                       **kw, **field)
        res["scv_spreads"] = {s: {k: t[k] for k in ("heading_sd", "speed_sd", "ade", "fde")}
                              for s, t in tuned.items()}
        res["provenance"] = provenance()
        path = out_dir / f"{sampler}.json"
        path.write_text(json.dumps(res, indent=1, sort_keys=True) + "\n")
        written.append(path)
    return written


def run_study(specs, runs_root, results_root, workers=None, status_only: bool = False,
              log=print, backend="local", address: str | None = None) -> bool:
    """Train (``run_queue``, exporting each finished run to ``results_root``) or, with
    ``status_only``, just print the status table; returns whether every run is done.
    ``backend``/``address``: where the runs train (``kagt_jax.training.backends``)."""
    best = lambda: {**best_vals(specs, results_root), **best_vals(specs, runs_root)}
    if status_only:
        st = status(specs, runs_root, results_root)
        log(status_table(st, best()))
        log(f"{sum(v == 'done' for v in st.values())} of {len(st)} done")
    else:
        st = run_queue(specs, runs_root, results_root, workers, log=log, export=export_run,
                       backend=backend, address=address)
        log(status_table(st, best()))
    return all(v == "done" for v in st.values())
