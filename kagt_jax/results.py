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

``bin/eval.py --run <folder>`` evaluates such a folder (no orbax checkpoint needed) and, with
the same K and seed, reproduces its ``result.json``.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import subprocess
from pathlib import Path

import jax
import numpy as np

from .config import REPO_ROOT, Config, DataConfig

RESULT_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "mean_ade", "mean_fde", "var_ade",
               "var_fde", "nll")
# The other samplers of every result.json (the mc numbers are the top-level keys), with the
# coherence chosen on the validation splits (docs/decisions.md, "Samplers and baselines").
OTHER_SAMPLERS = {"qmc": {}, "coherent": {"coherence": 1.0}}
SAMPLER_KEYS = ("ade", "fde", "joint_ade", "joint_fde", "var_ade", "var_fde")


def run_folder_name(cfg: Config, tag: str | None = None) -> str:
    name = f"{cfg.scene}-{cfg.model.variant}-a{cfg.train.alpha:g}-s{cfg.train.seed}"
    return f"{name}-{tag}" if tag else name


def flatten_variables(variables: dict) -> dict[str, np.ndarray]:
    """``{'params': {...}, 'batch_stats': {...}}`` -> ``{'params/a/b': array}``."""
    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(variables):
        key = "/".join(str(getattr(p, "key", p)) for p in path)
        out[key] = np.asarray(leaf)
    return out


def unflatten_variables(flat: dict[str, np.ndarray]) -> dict:
    out: dict = {}
    for key, arr in flat.items():
        node = out
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = arr
    return out


def save_variables_npz(path, variables: dict) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **flatten_variables(variables))
    tmp.replace(path)


def load_variables_npz(path, like: dict) -> dict:
    """Variables from ``best.npz``, checked leaf by leaf against the structure of ``like``."""
    path = Path(path)
    try:
        with np.load(path) as z:
            flat = {k: z[k] for k in z.files}
    except Exception as e:  # zip/pickle/format errors all mean the same thing to a user
        raise ValueError(f"{path}: not a readable npz file ({e})") from e
    want = flatten_variables(like)
    missing = sorted(set(want) - set(flat))
    extra = sorted(set(flat) - set(want))
    if missing or extra:
        raise ValueError(f"{path}: does not match the run's model config "
                         f"(missing {missing[:4]}, unexpected {extra[:4]})")
    for k, a in want.items():
        if flat[k].shape != a.shape:
            raise ValueError(f"{path}: {k} has shape {flat[k].shape}, the model needs {a.shape}")
        if not np.all(np.isfinite(flat[k])):
            raise ValueError(f"{path}: {k} holds non-finite values")
    return unflatten_variables({k: flat[k].astype(want[k].dtype) for k in want})


def _git_state() -> str:
    """``<short HEAD>`` (``+uncommitted-changes`` when kagt_jax/, bin/ or configs/ differ from
    it), or ``""`` outside a git checkout."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO_ROOT,
                                capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "kagt_jax", "bin",
                                "configs"], cwd=REPO_ROOT, timeout=10).returncode != 0
        return commit + ("+uncommitted-changes" if commit and dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


# Read once, when this process loads the package: the code it runs. A study queue exports
# runs for hours while the checkout moves on; asking git at export time would name a commit
# whose code this process never loaded.
LOADED_COMMIT = _git_state()


def provenance() -> dict:
    """Machine, jax version and ``commit``: the checkout's state when this process imported
    ``kagt_jax.results`` (``LOADED_COMMIT``), not at the time of the call."""
    return {"machine": f"{platform.machine()} {platform.node()}, "
                       f"{jax.devices()[0].platform}", "jax": jax.__version__,
            "commit": LOADED_COMMIT or "unknown"}


def test_result(cfg: Config, variables: dict, samples: int = 20, seed: int = 0,
                data_root=None) -> dict:
    """The run's test numbers on its own scene (see the module docstring)."""
    from .data import load_split
    from .evaluate import evaluate

    # Evaluation as bin/eval.py does it (the default data config), so that the same K and
    # seed give the same numbers there.
    data_cfg = dataclasses.replace(DataConfig(), obs_len=cfg.data.obs_len,
                                   pred_len=cfg.data.pred_len, min_peds=cfg.data.min_peds)
    src = {"run": lambda scene: (cfg.model, variables) if scene == cfg.scene else None}
    splits = {cfg.scene: load_split(cfg.scene, "test", data_cfg, data_root)}
    res = evaluate(src, samples=samples, seed=seed, data_cfg=data_cfg, splits=splits)
    s = res["models"]["run"]["scenes"][cfg.scene]
    out = {k: float(s[k]) for k in RESULT_KEYS}
    out.update({"scene": cfg.scene, "samples": samples, "seed": seed, "split": "test",
                "n_peds": int(s["n_peds"]), "sampler": "mc", "samplers": {}})
    for name, kw in OTHER_SAMPLERS.items():
        r = evaluate(src, samples=samples, seed=seed, data_cfg=data_cfg, splits=splits,
                     sampler=name, **kw)
        o = r["models"]["run"]["scenes"][cfg.scene]
        out["samplers"][name] = {**{k: float(o[k]) for k in SAMPLER_KEYS}, **kw}
    return out


def reevaluate(folder, samples: int = 20, seed: int = 0, data_root=None) -> Path:
    """Rewrite a results folder's ``result.json`` from its own ``best.npz`` (after a change
    to evaluation); the tag (a name suffix) is kept."""
    from .checkpoint import RunDir

    folder = Path(folder).resolve()
    cfg = RunDir(folder).read_config()
    base = run_folder_name(cfg)
    tag = folder.name[len(base) + 1:] if folder.name.startswith(base + "-") else None
    return export_run(folder, folder.parent, tag, samples, seed, data_root)


def export_run(run_dir, out_root="results/runs", tag: str | None = None, samples: int = 20,
               seed: int = 0, data_root=None, extra: dict | None = None) -> Path:
    """Copy a finished run's small files, its best variables and its test result to
    ``out_root/<name>``; returns that folder. ``extra`` is merged into ``result.json``."""
    from .checkpoint import RunDir, load_run_variables

    run = RunDir(run_dir)
    cfg, variables = load_run_variables(run.path)
    dest = Path(out_root) / run_folder_name(cfg, tag)
    dest.mkdir(parents=True, exist_ok=True)
    if dest.resolve() != run.path:  # else: re-evaluating a results folder in place
        for f in ("config.json", "metrics.jsonl", "best.json"):
            shutil.copyfile(run.path / f, dest / f)
        save_variables_npz(dest / "best.npz", variables)
    result = test_result(cfg, variables, samples, seed, data_root)
    from .health import run_health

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
        result["recompute"] = test_result(cfg, v_re, samples, seed, data_root)
        result["recompute"]["best"] = {"epoch": b["epoch"],
                                       "val_loss": b.get("val_loss_recompute")}
    if extra:
        result.update(extra)
    (dest / "result.json").write_text(json.dumps(result, indent=2) + "\n")
    return dest
