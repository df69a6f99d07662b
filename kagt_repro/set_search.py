"""Issue 49, item 2: a Ray Tune search of the learned sample set's settings, on validation only.

The set head (``kagt_jax.model.sample_set``) was fitted with settings chosen once (hidden 256,
relax 0.05, fde_weight 0.5, lr 1e-3, 2 copies, 30 epochs). This searches them on the frozen
KAGT rb backbones of the search cells (``SEARCH_SCENES`` x ``SEARCH_SEEDS``, the committed
``results/runs/<scene>-st_graph-a0.3-s<seed>-rb_tables`` folders):

- **objective** (written down before the first search, docs/decisions.md, "The set head's
  search"): the mean over the cells of the val split's per-agent best-of-20 ADE + FDE after
  each epoch; a trial's score is its best epoch's (``best_score``). No test split is read;
- **scheduler**: ASHA on the epochs (``grace`` epochs at least, a third kept per rung);
- **search**: random points of ``SPACE`` from a fixed seed (the same trials on any machine);
- **resumable**: the experiment lives in ``<storage>/<name>``; running the same command again
  restores it (finished trials kept, the unfinished ones run again);
- **where**: a local Ray on this machine (one trial per core, each on one XLA thread) or a
  cluster (``address``).

The frozen backbone's features are extracted once per cell and number of copies
(``cell_data``, cached as ``.npz`` beside the experiment): a trial is only the head's fit.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from kagt_jax.config import REPO_ROOT, SCENES, run_data_config
from kagt_jax.data import load_split
from kagt_jax.model.sample_set import BEFORE_SPEED, FIRST_SETTINGS, SetConfig
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import extract, fit_epochs

SEARCH_SCENES = ("eth", "hotel", "zara1")
SEARCH_SEEDS = (0,)
SEARCH_CELLS = tuple((s, d) for s in SEARCH_SCENES for d in SEARCH_SEEDS)
RUNS = REPO_ROOT / "results" / "runs"
OUT = REPO_ROOT / "results" / "set_search"
METRIC = "score"  # mean over the cells of val best-of-20 ADE + FDE (lower is better)
MARGIN_M = 0.005  # what the best trial must gain over today's config to be chosen
ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def space() -> dict:
    """The searched settings (``SetConfig`` fields) as Tune distributions; the default
    config's values all lie inside. Hidden 1024 and 4 copies were in the first draft and
    taken out before any result: one such trial took 127 s an epoch on this 2-core box
    against 6.4 s for today's config (docs/decisions.md, "The set head's search")."""
    from ray import tune

    return {
        "hidden": tune.choice([128, 256, 512]),
        "depth": tune.choice([2, 3]),
        "relax": tune.loguniform(0.005, 0.3),
        "fde_weight": tune.uniform(0.0, 2.0),
        "mean_weight": tune.loguniform(0.05, 2.0),
        "lr": tune.loguniform(2e-4, 5e-3),
        "batch": tune.choice([256, 512, 1024]),
        "copies": tune.choice([1, 2]),
        "epochs": tune.choice([20, 30, 45]),
    }


SEARCHED = ("hidden", "depth", "relax", "fde_weight", "mean_weight", "lr", "batch", "copies",
            "epochs")


def default_point() -> dict:
    """The set head's first settings (``FIRST_SETTINGS``, the defaults before the search) as
    a point of the space: the first trial, the bar to beat."""
    return {k: FIRST_SETTINGS[k] for k in SEARCHED}


def run_folder(scene: str, seed: int, runs=RUNS) -> Path:
    return Path(runs) / f"{scene}-st_graph-a0.3-s{seed}-rb_tables"


def cell_data(scene: str, seed: int, copies: int, cache: Path, runs=RUNS) -> tuple[dict, dict]:
    """``(train, val)``: ``extract``'s arrays of one cell's train split (``copies``) and val
    split, from ``cache`` or extracted there (set seed 0, as the committed sets)."""
    cache = Path(cache)
    f = cache / f"{scene}-s{seed}-c{copies}.npz"
    if f.is_file():
        with np.load(f) as z:
            return ({k[3:]: z[k] for k in z.files if k.startswith("tr_")},
                    {k[3:]: z[k] for k in z.files if k.startswith("va_")})
    cfg, variables = load_run_variables(run_folder(scene, seed, runs))
    data_cfg = run_data_config(cfg)
    tr = extract(cfg.model, variables, load_split(scene, "train", data_cfg), data_cfg, copies)
    va = extract(cfg.model, variables, load_split(scene, "val", data_cfg), data_cfg, 1)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = f.with_suffix(".tmp.npz")
    np.savez(tmp, **{f"tr_{k}": v for k, v in tr.items()}, **{f"va_{k}": v for k, v in va.items()})
    os.replace(tmp, f)
    return tr, va


def set_config(point: dict) -> SetConfig:
    """A search point as a ``SetConfig``: the searched fields, and the speed options as the
    search ran them (off: ``BEFORE_SPEED``)."""
    return SetConfig(**BEFORE_SPEED,
                     **{k: type(getattr(SetConfig(), k))(point[k]) for k in SEARCHED})


def score_epochs(point: dict, cells, cache: Path, runs=RUNS):
    """Yields ``{"epoch", "score", "best_score", "val_ade", "val_fde"}`` after each epoch of
    the point's fit on every cell (the cells in lock-step): the trial's reports."""
    cfg = set_config(point)
    data = [cell_data(sc, sd, cfg.copies, cache, runs) for sc, sd in cells]
    fits = [fit_epochs(tr, va, cfg) for tr, va in data]
    best = math.inf
    for rows in zip(*fits, strict=True):
        ade = float(np.mean([r["val_ade"] for r, _ in rows]))
        fde = float(np.mean([r["val_fde"] for r, _ in rows]))
        best = min(best, ade + fde)
        yield {"epoch": rows[0][0]["epoch"] + 1, METRIC: ade + fde, "best_score": best,
               "val_ade": ade, "val_fde": fde}


def _trainable(point, cells=(), cache="", runs=""):
    from ray import tune

    for report in score_epochs(point, cells, Path(cache), Path(runs)):
        tune.report(report)


def search(name: str = "set_search", samples: int = 24, storage: Path | None = None,
           address: str | None = None, cpus: int | None = None, grace: int = 5,
           cells=None, runs=RUNS, seed: int = 0, log=print):
    """Run (or resume) the search; returns Tune's ``ResultGrid``. ``samples``: trials drawn
    (the first is ``default_point``); ``cpus``: trials at once on a local Ray (default: the
    cores this process may use)."""
    import ray
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler
    from ray.tune.search import BasicVariantGenerator

    cells = [tuple(c) for c in (cells or SEARCH_CELLS)]
    storage = Path(storage or REPO_ROOT / "runs" / "tune").resolve()
    cache = storage / "features"
    for c in space()["copies"].categories:
        for sc, sd in cells:  # extracted here, once, before the trials ask for them
            cell_data(sc, sd, c, cache, runs)
    log(f"features of {len(cells)} cell(s) in {cache}")
    env = {"XLA_FLAGS": ONE_THREAD, "RAY_worker_niceness": "0"}
    os.environ.setdefault("RAY_worker_niceness", "0")
    if address:
        ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False)
    else:
        ray.init(num_cpus=cpus or len(os.sched_getaffinity(0)), include_dashboard=False,
                 runtime_env={"env_vars": env}, log_to_driver=False)
    trainable = tune.with_resources(
        tune.with_parameters(_trainable, cells=cells, cache=str(cache), runs=str(runs)),
        {"cpu": 1})
    path = storage / name
    if tune.Tuner.can_restore(str(path)):
        log(f"resuming {path}")
        tuner = tune.Tuner.restore(str(path), trainable, resume_unfinished=True,
                                   resume_errored=True)
    else:
        max_t = max(space()["epochs"].categories)
        tuner = tune.Tuner(
            trainable, param_space=space(),
            tune_config=tune.TuneConfig(
                metric=METRIC, mode="min", num_samples=samples,
                scheduler=ASHAScheduler(time_attr="epoch", max_t=max_t, grace_period=grace,
                                        reduction_factor=3),
                search_alg=BasicVariantGenerator(points_to_evaluate=[default_point()],
                                                 random_state=seed)),
            run_config=tune.RunConfig(name=name, storage_path=str(storage), verbose=1))
    return tuner.fit()


def trials_table(grid) -> list[dict]:
    """One row per trial: its point, epochs run, best score (and its ADE / FDE), sorted."""
    rows = []
    for r in grid:
        df = r.metrics_dataframe
        if df is None or METRIC not in df:
            rows.append({**{k: r.config.get(k) for k in SEARCHED}, "epochs_run": 0,
                         "best_score": None, "error": str(r.error)[:200] if r.error else None})
            continue
        i = int(df[METRIC].idxmin())
        rows.append({**{k: r.config[k] for k in SEARCHED}, "epochs_run": int(df["epoch"].max()),
                     "best_score": float(df[METRIC][i]), "best_epoch": int(df["epoch"][i]),
                     "val_ade": float(df["val_ade"][i]), "val_fde": float(df["val_fde"][i])})
    return sorted(rows, key=lambda r: math.inf if r["best_score"] is None else r["best_score"])


def write_results(rows: list[dict], out: Path = OUT, meta: dict | None = None) -> Path:
    """``trials.json`` (every trial) and ``chosen.json`` (the best completed point, with
    ``meta``: command, budget, cells, commit) under ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "trials.json").write_text(json.dumps(rows, indent=1) + "\n")
    done = [r for r in rows if r["best_score"] is not None]
    default = next((r for r in done if all(r[k] == v for k, v in default_point().items())),
                   None)
    best = done[0]
    # the rule (docs/decisions.md, "The set head's search"): a margin over today's config
    keep = default is not None and best["best_score"] > default["best_score"] - MARGIN_M
    pick = default if keep else best
    chosen = {"config": {k: pick[k] for k in SEARCHED}, "best_score": pick["best_score"],
              "val_ade": pick["val_ade"], "val_fde": pick["val_fde"],
              "rule": f"the best trial if it beats today's config by {MARGIN_M} m of ADE + FDE",
              "kept_default": keep, "best": best, "default": default, **(meta or {})}
    (out / "chosen.json").write_text(json.dumps(chosen, indent=1) + "\n")
    return out


def render(rows: list[dict], top: int = 12) -> str:
    """A Markdown table of the ``top`` best trials."""
    head = ("| rank | hidden | depth | relax | fde_weight | mean_weight | lr | batch | copies "
            "| epochs | epochs run | val ADE | val FDE | ADE + FDE |")
    lines = [head, "|" + "---|" * 14]
    for i, r in enumerate([r for r in rows if r["best_score"] is not None][:top], 1):
        lines.append(f"| {i} | {r['hidden']} | {r['depth']} | {r['relax']:.3g} | "
                     f"{r['fde_weight']:.2f} | {r['mean_weight']:.3g} | {r['lr']:.2e} | "
                     f"{r['batch']} | {r['copies']} | "
                     f"{r['epochs']} | {r['epochs_run']} | {r['val_ade']:.4f} | "
                     f"{r['val_fde']:.4f} | {r['best_score']:.4f} |")
    return "\n".join(lines)


REFIT = "refit"  # <out>/refit/<scene>-s<seed>.json, one file a cell


def refit(points: dict, seed: int = 0, scenes=SCENES, runs=RUNS, out: Path = OUT,
          log=print) -> dict:
    """Fit each of ``points`` (``{label: point}``, e.g. the chosen and today's) on the KAGT
    rb run of every scene and ``seed`` at this commit, keep the epoch of the lowest val ADE
    (the committed sets' rule), and score it on the scene's test split (every metric:
    ``forecaster._test``), beside the committed ``kagt_plus`` set of the same run. One file
    a cell, ``<out>/refit/<scene>-s<seed>.json``, written as each fit ends (a rerun skips
    what is there; two processes may take different scenes)."""
    from kagt_jax.evaluation.evaluate import SampleSetSource
    from kagt_jax.provenance import loaded_commit
    from kagt_jax.training.sample_set import SET_JSON, fit_arrays
    from kagt_repro.forecaster import _test

    cache = REPO_ROOT / "runs" / "tune" / "features"  # the search's: extracted once a cell

    done = {}
    for sc in scenes:
        path = Path(out) / REFIT / f"{sc}-s{seed}.json"
        cell = json.loads(path.read_text()) if path.is_file() else {}
        folder = run_folder(sc, seed, runs)
        cfg, variables = load_run_variables(folder)
        committed = json.loads((folder / SET_JSON).read_text())
        cell["kagt_plus (committed)"] = {"val_ade": committed["val_ade"],
                                         "val_fde": committed["val_fde"],
                                         "test": committed["test"], "commit": committed["commit"]}
        for label, point in points.items():
            if label in cell:
                continue
            set_cfg = set_config(point)
            # the arrays fit_sample_set would extract (set seed 0), shared by the points
            set_vars, rep = fit_arrays(*cell_data(sc, seed, set_cfg.copies, cache, runs),
                                       set_cfg, log=None)
            test = _test(SampleSetSource((cfg.model, variables), (set_vars, set_cfg)), cfg)
            cell[label] = {"point": point, "val_ade": rep["val_ade"], "val_fde": rep["val_fde"],
                           "best_epoch": rep["best_epoch"], "test": test,
                           "commit": loaded_commit()}
            log(f"{sc} s{seed} {label}: val {rep['val_ade']:.4f} / {rep['val_fde']:.4f}, test "
                f"{test['ade']:.4f} / {test['fde']:.4f}")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(cell, indent=1) + "\n")
        done[f"{sc}-s{seed}"] = cell
    return done


REFIT_KEYS = (("ade", "ADE"), ("fde", "FDE"), ("joint_ade", "joint ADE"),
              ("joint_fde", "joint FDE"), ("mean_ade", "K=1 ADE"), ("kde_nll", "KDE-NLL"),
              ("col1", "Col-I"))


def refit_table(out: Path = OUT) -> str:
    """Markdown: per label (``refit``'s points and the committed ``kagt_plus``), the mean
    over the seeds that have all five scenes of each scene's test numbers, and their AVG."""
    cells: dict = {}
    for f in sorted((Path(out) / REFIT).glob("*-s*.json")):
        scene, seed = f.stem.rsplit("-s", 1)
        for label, r in json.loads(f.read_text()).items():
            cells.setdefault(label, {}).setdefault(int(seed), {})[scene] = r
    lines = ["| model | seeds | " + " | ".join(n for _, n in REFIT_KEYS) + " | val ADE | val FDE |",
             "|---|---|" + "---|" * (len(REFIT_KEYS) + 2)]
    for label, by_seed in cells.items():
        seeds = sorted(s for s, sc in by_seed.items() if set(sc) >= set(SCENES))
        if not seeds:
            continue
        def avg(get, by_seed=by_seed, seeds=seeds):
            return np.mean([np.mean([get(by_seed[s][sc]) for sc in SCENES])
                            for s in seeds])

        vals = [avg(lambda r, k=k: r["test"][k]) for k, _ in REFIT_KEYS]
        val_a, val_f = avg(lambda r: r["val_ade"]), avg(lambda r: r["val_fde"])
        lines.append(f"| {label} | {', '.join(map(str, seeds))} | "
                     + " | ".join(f"{v:.3f}" for v in vals) + f" | {val_a:.4f} | {val_f:.4f} |")
    lines += ["", "| model | seeds | " + " | ".join(SCENES) + " |",
              "|---|---|" + "---|" * len(SCENES)]
    for label, by_seed in cells.items():
        seeds = sorted(s for s, sc in by_seed.items() if set(sc) >= set(SCENES))
        if seeds:
            row = [f"{np.mean([by_seed[s][sc]['test']['ade'] for s in seeds]):.3f} / "
                   f"{np.mean([by_seed[s][sc]['test']['fde'] for s in seeds]):.3f}"
                   for sc in SCENES]
            lines.append(f"| {label} | {', '.join(map(str, seeds))} | " + " | ".join(row) + " |")
    return "\n".join(lines)
