"""Run folders and orbax checkpoints.

A run folder holds ``config.json`` (the full Config), ``metrics.jsonl`` (one line per epoch),
``best.json`` (best epoch and validation loss) and ``ckpt/latest/<epoch>`` (for resuming) and
``ckpt/best/<epoch>`` (for evaluation), each an orbax checkpoint of the train state
``{"params", "batch_stats", "opt_state", "step"}``; one of each is kept.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from .config import Config, config_from_dict


class RunDir:
    def __init__(self, path):
        self.path = Path(path).resolve()
        self._mgr = {}

    def manager(self, which: str) -> ocp.CheckpointManager:
        if which not in self._mgr:
            opts = ocp.CheckpointManagerOptions(max_to_keep=1, create=True)
            self._mgr[which] = ocp.CheckpointManager(self.path / "ckpt" / which, options=opts)
        return self._mgr[which]

    # -- config and logs
    def write_config(self, cfg: Config) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))

    def read_config(self) -> Config:
        p = self.path / "config.json"
        if not p.is_file():
            raise FileNotFoundError(f"{self.path} is not a run folder (no config.json)")
        return config_from_dict(json.loads(p.read_text()), str(p))

    def read_history(self) -> list[dict]:
        p = self.path / "metrics.jsonl"
        if not p.is_file():
            return []
        return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]

    def write_history(self, history: list[dict]) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "metrics.jsonl").write_text("".join(json.dumps(h) + "\n" for h in history))

    def append_history(self, row: dict) -> None:
        with open(self.path / "metrics.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")

    def read_best(self) -> dict | None:
        p = self.path / "best.json"
        return json.loads(p.read_text()) if p.is_file() else None

    def write_best(self, info: dict) -> None:
        tmp = self.path / "best.json.tmp"
        tmp.write_text(json.dumps(info))
        tmp.replace(self.path / "best.json")

    # -- checkpoints
    def save(self, which: str, epoch: int, state) -> None:
        m = self.manager(which)
        m.save(epoch, args=ocp.args.StandardSave(state), force=True)

    def latest_epoch(self, which: str) -> int | None:
        if not (self.path / "ckpt" / which).is_dir():
            return None
        return self.manager(which).latest_step()

    def restore(self, which: str, like, epoch: int | None = None):
        epoch = self.latest_epoch(which) if epoch is None else epoch
        if epoch is None:
            raise FileNotFoundError(f"{self.path}: no {which!r} checkpoint")
        abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
        return epoch, self.manager(which).restore(epoch, args=ocp.args.StandardRestore(abstract))

    def wait(self) -> None:
        for m in self._mgr.values():
            m.wait_until_finished()

    def close(self) -> None:
        for m in self._mgr.values():
            m.wait_until_finished()
            m.close()
        self._mgr = {}


def run_name(cfg: Config) -> str:
    """The row name of a run in the tables: ``<variant>-a<alpha>-s<seed>`` (scene-free)."""
    return f"{cfg.model.variant}-a{cfg.train.alpha:g}-s{cfg.train.seed}"


def load_run_variables(path) -> tuple[Config, dict]:
    """``(config, {'params', 'batch_stats'})`` of a run folder's best checkpoint.

    A committed results folder (``best.npz``, see ``kagt_jax.results``) needs no orbax
    checkpoint; a training run folder is read from ``ckpt/best``.
    """
    from .results import load_variables_npz
    from .train import init_state  # local: train imports this module

    run = RunDir(path)
    cfg = run.read_config()
    like = init_state(cfg, steps_per_epoch=1)
    if (run.path / "best.npz").is_file() and not (run.path / "ckpt" / "best").is_dir():
        v = {"params": like["params"], "batch_stats": like["batch_stats"]}
        return cfg, load_variables_npz(run.path / "best.npz", v)
    _, state = run.restore("best", like)
    run.close()
    return cfg, {"params": state["params"], "batch_stats": state["batch_stats"]}


def run_sources(paths) -> dict:
    """Group run folders into table rows: ``{name: scene -> (ModelConfig, variables) | None}``.

    Runs of the same variant, alpha and seed on different scenes share one row; a second run
    of a row on a scene it already has gets its own row, named after its folder.
    """
    rows: dict[str, dict] = {}
    for p in paths:
        cfg = RunDir(p).read_config()
        name = run_name(cfg)
        if cfg.scene in rows.get(name, {}):  # two runs of one row on one scene: use folders
            name = Path(p).resolve().name
        rows.setdefault(name, {})[cfg.scene] = Path(p)

    def source(by_scene):
        cache = {}

        def get(scene):
            if scene not in by_scene:
                return None
            if scene not in cache:
                cfg, variables = load_run_variables(by_scene[scene])
                cache[scene] = (cfg.model, variables)
            return cache[scene]

        return get

    return {name: source(by_scene) for name, by_scene in rows.items()}
