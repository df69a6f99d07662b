"""Typed configuration: dataclasses loaded from ``configs/*.toml``.

A TOML file has up to four tables, ``[data]``, ``[model]``, ``[train]`` and a top-level
``scene`` key; every key is optional and falls back to the defaults below (the paper's
settings). Unknown keys are an error that names the file and the key.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from kagt_jax.errors import UserError
from kagt_jax.variants import VARIANTS  # noqa: F401  (re-exported)

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")  # ETH/UCY, the standard data root
SCENE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")  # any scene folder under a data root
REPO_ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class DataConfig:
    """Windowing and batching of ETH/UCY (READING section 1)."""

    data_root: str | None = None  # None: $KAGT_DATA_ROOT, else the bundled ETH/UCY split
    obs_len: int = 8
    pred_len: int = 12
    min_peds: int = 2
    # Pedestrian-count buckets: a window with N pedestrians is padded to the smallest bucket >= N.
    buckets: tuple[int, ...] = (4, 8, 12, 16, 24, 32, 48, 64)
    # Test-time buckets (kagt_jax.evaluation.evaluate): fewer shapes, less compilation; the
    # numbers do not depend on them (the samples are drawn per pedestrian).
    eval_buckets: tuple[int, ...] = (8, 16, 32, 64)
    cache_dir: str | None = None  # None: $KAGT_CACHE_DIR, else ~/.cache/kagt-jax
    # Pixel data and other frame rates (kagt_jax.data.convert): an image-to-world 3x3
    # homography file (the ETH H.txt convention) or metres per pixel, and every frame_step-th
    # frame kept (25 fps video: 10, for the 0.4 s steps the models know).
    homography: str | None = None
    scale: float | None = None
    frame_step: int = 1


@dataclass(frozen=True)
class ModelConfig:
    """The model family of READING section 3; ``base`` is Social-STGCNN."""

    variant: str = "st_graph"
    feat: int = 5  # feature width after the lift (paper: 5)
    heads: int = 4
    d_k: int = 8
    reshape: str = "reference"  # "reference" (raw C-order reshape) or "transpose"
    n_txpcnn: int = 5  # the reference stores 5 and applies 4 (see ARCH.md)
    bn_stats: str = "window"  # "window" (reference: one sequence per forward) or "batch"
    bn_momentum: float = 0.1
    bn_eps: float = 1e-5
    # BatchNorm scale init: "uniform" (U(0, 1), the PyTorch <= 1.1 default that the released
    # Social-STGCNN runs were trained with: their BatchNorm scales are spread over (0, 1)) or
    # "ones" (PyTorch >= 1.2). docs/decisions.md, "Training parity".
    bn_scale_init: str = "uniform"
    # The KAGT readings (docs/decisions.md, "KAGT readings"; their names are the paper
    # reproduction's, kagt_repro.readings); the defaults are the reading the screening chose,
    # "rb" (docs/screening.md); the committed study's is configs/kagt_study.toml.
    attn_act: str = "block"  # "inner" (PReLU inside each attention graph conv) or "block"
    attn_distance: bool = True  # spatial attention logits get -w_h * distance (metres)
    spatial_norm: str = "residual"  # after the spatial attention: "bn", "residual" or "layer"


@dataclass(frozen=True)
class TrainConfig:
    """The paper's schedule: SGD, lr 0.01, x0.2 from epoch 150, 250 epochs, 128 windows/update."""

    epochs: int = 250
    lr: float = 0.01
    lr_decay_epoch: int = 150
    lr_decay: float = 0.2
    batch_size: int = 128
    alpha: float = 0.3
    seed: int = 0  # parameter init and the loss RNG (MMD samples)
    data_seed: int = 0  # the shuffle; separate so sweep members share batches
    # "bucketed" (batches within an N bucket), "mixed" (random batches padded to their
    # largest window) or "iid" (random batches, as the reference, packed by size into
    # micro-batches of at most ``micro_nodes`` padded pedestrians: the mixed composition at
    # about the bucketed cost).
    batching: str = "iid"
    micro_nodes: int = 256
    # How an "iid" micro-batch lays out its windows (the other batchings ignore it): "rows"
    # (several windows side by side in rows of ``pack_widths`` slots, kagt_jax/data/packing.py:
    # fewer empty slots, the same per-window losses and statistics; docs/decisions.md, "Packed
    # rows") or "buckets" (a row of its bucket's width per window: the trainer of every run
    # before 2026-12-22).
    # ``pack_widths``: None = the variant's (kagt_jax.variants; ``pack_widths(cfg)``).
    packing: str = "rows"
    pack_widths: tuple[int, ...] | None = None
    mmd_max: int = 256  # fixed size of the MMD pedestrian subset
    # BatchNorm statistics for validation and the saved checkpoints: "running" (the
    # reference's running averages, set by the epoch's last windows) or "recompute" (the
    # average per-window statistics of ``bn_eval_windows`` fixed random training windows).
    bn_eval: str = "running"
    bn_eval_windows: int = 512
    # With bn_eval = "running": also log the validation NLL under recomputed statistics
    # (``val_loss_recompute``) and keep that criterion's best variables (best_recompute.npz).
    also_recompute: bool = False
    # The MMD term: "squared" (biased MMD^2, the committed study's reading) or "unsquared"
    # (sqrt(MMD^2), the paper's definition of L_mmd as the discrepancy itself; reading "rb").
    mmd_form: str = "unsquared"
    # Training-time augmentation (beyond the paper; off by default): each window rotated by
    # a uniform random angle, and its speed scaled by a log-uniform factor in
    # [1 / augment_speed, augment_speed] (1.0: off).
    augment_rotate: bool = False
    augment_speed: float = 1.0
    augment_flip: bool = False  # each window mirrored (y -> -y) with probability 1/2
    max_train_windows: int | None = None  # subsample (for smoke tests)
    checkpoint_every: int = 1


# Fields a config.json must have to be read as it was trained: a run folder written before
# they existed was trained with other values than today's defaults (the committed study's
# KAGT reading; the bucketed trainer before packed rows) and is refused until
# scripts/migrate_runs.py has written them in.
REQUIRED_RUN_FIELDS = (("model", "attn_act"), ("model", "attn_distance"),
                       ("model", "spatial_norm"), ("train", "mmd_form"), ("train", "packing"))


@dataclass(frozen=True)
class Config:
    scene: str = "hotel"
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)

    def replace(self, **sections) -> Config:
        """``cfg.replace(train={"epochs": 2}, scene="eth")``: a copy with some fields changed."""
        out = {}
        for name, value in sections.items():
            if isinstance(value, dict):
                out[name] = dataclasses.replace(getattr(self, name), **value)
            else:
                out[name] = value
        return dataclasses.replace(self, **out)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def check_type(value, annotation: str, where: str):
    """``value`` checked against a field's annotation (``int``, ``float``, ``str``, ``bool``,
    ``tuple[int, ...]``, optionally ``| None``); returns it normalised (int -> float for a
    float field, list -> tuple). A mismatch is a ``ValueError`` naming ``where``."""
    ann = annotation.replace(" ", "")
    if value is None:
        if "None" in ann.split("|"):
            return None
        raise UserError(f"{where}: must be set (got nothing)")
    base = ann.split("|")[0]
    ok = {"int": lambda v: isinstance(v, int) and not isinstance(v, bool),
          "float": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
          "str": lambda v: isinstance(v, str), "bool": lambda v: isinstance(v, bool)}
    if base.startswith("tuple"):
        if isinstance(value, list | tuple) and all(ok["int"](v) for v in value):
            return tuple(value)
        raise UserError(f"{where}: must be a list of whole numbers (got {value!r})")
    if base in ok and not ok[base](value):
        kind = {"int": "a whole number", "float": "a number", "str": "a string",
                "bool": "true or false"}[base]
        raise UserError(f"{where}: must be {kind} (got {value!r})")
    return float(value) if base == "float" else value


def _build(cls, table: dict, where: str):
    names = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    if not isinstance(table, dict):
        raise UserError(f"{where}: must be a table of keys (got {table!r})")
    for key, value in table.items():
        if key not in names:
            raise UserError(f"{where}: unknown key {key!r} (known: {', '.join(names)})")
        kwargs[key] = check_type(value, str(names[key].type), f"{where} {key}")
    return cls(**kwargs)


def config_from_dict(d: dict, where: str = "<dict>") -> Config:
    """Build a Config from nested dicts (as TOML or ``to_dict`` give them)."""
    d = dict(d)
    sections = {"data": DataConfig, "model": ModelConfig, "train": TrainConfig}
    kwargs = {}
    for name, cls in sections.items():
        kwargs[name] = _build(cls, d.pop(name, {}) or {}, f"{where} [{name}]")
    if "scene" in d:
        kwargs["scene"] = d.pop("scene")
    if d:
        raise UserError(f"{where}: unknown top-level key(s) {sorted(d)}")
    cfg = Config(**kwargs)
    validate(cfg)
    return cfg


def load_json_config(path: str | os.PathLike) -> Config:
    """A run's ``config.json`` (as ``Config.to_dict`` writes it), validated."""
    path = Path(path)
    try:
        table = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise UserError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(table, dict):
        raise UserError(f"{path}: a config must be a JSON object")
    return config_from_json(table, str(path))


def config_from_json(table: dict, where: str = "config") -> Config:
    """A config as ``Config.to_dict`` wrote it: fields added since it was written (e.g.
    ``data.frame_step``) take their defaults, except ``REQUIRED_RUN_FIELDS``, whose defaults
    are not what such a run was trained with: a table without them is refused with the
    command that migrates its folder."""
    missing = [f"{sec}.{k}" for sec, k in REQUIRED_RUN_FIELDS
               if isinstance(table.get(sec), dict) and k not in table[sec]]
    if missing:
        raise UserError(f"{where}: written by an older version (no {', '.join(missing)}); "
                        "migrate its run folder first: python scripts/migrate_runs.py "
                        "FOLDER (its config then says what the run was trained with)")
    return config_from_dict(dict(table), where)


def load_config(path: str | os.PathLike | None = None) -> Config:
    """Load a TOML config (``None``: the defaults, which are the paper's settings); a
    ``.json`` file is read as a run's ``config.json``."""
    if path is None:
        return Config()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file not found: {path}")
    if path.suffix == ".json":
        return load_json_config(path)
    with open(path, "rb") as f:
        try:
            table = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise UserError(f"{path}: invalid TOML: {e}") from e
    return config_from_dict(table, str(path))


def _range(where: str, value, lo=None, hi=None, lo_open=False, none_ok=False) -> None:
    if value is None and none_ok:
        return
    bad = not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value)
    if not bad and lo is not None:
        bad = value <= lo if lo_open else value < lo
    if not bad and hi is not None:
        bad = value > hi
    if bad:
        rng = (f"{'>' if lo_open else '>='} {lo:g}" if lo is not None else "") + \
              (f" and <= {hi:g}" if hi is not None else "")
        raise UserError(f"{where} must be a finite number {rng.strip()} (got {value!r})")


def validate_types(cfg: Config) -> None:
    """Every field of every section has its declared type (``check_type``)."""
    if not isinstance(cfg.scene, str):
        raise UserError(f"scene must be a string (got {cfg.scene!r})")
    for sec in ("data", "model", "train"):
        obj = getattr(cfg, sec)
        for f in dataclasses.fields(obj):
            check_type(getattr(obj, f.name), str(f.type), f"{sec}.{f.name}")


def validate(cfg: Config) -> None:
    """Types, ranges and combinations of every field; a ``ValueError`` names the key."""
    validate_types(cfg)
    d, m, t = cfg.data, cfg.model, cfg.train
    for key, lo in (("epochs", 1), ("batch_size", 1), ("checkpoint_every", 1), ("mmd_max", 1),
                    ("seed", 0), ("data_seed", 0), ("lr_decay_epoch", 0)):
        _range(f"train.{key}", getattr(t, key), lo)
    _range("train.max_train_windows", t.max_train_windows, 1, none_ok=True)
    _range("train.lr", t.lr, 0, lo_open=True)
    _range("train.lr_decay", t.lr_decay, 0, lo_open=True)
    _range("train.alpha", t.alpha, 0)
    for key, lo in (("feat", 1), ("heads", 1), ("d_k", 1), ("n_txpcnn", 2)):
        _range(f"model.{key}", getattr(m, key), lo)
    _range("model.bn_momentum", m.bn_momentum, 0, 1, lo_open=True)
    _range("model.bn_eps", m.bn_eps, 0, lo_open=True)
    for key, lo in (("obs_len", 2), ("pred_len", 1), ("min_peds", 1)):
        _range(f"data.{key}", getattr(d, key), lo)
    _range("data.frame_step", d.frame_step, 1)
    _range("data.scale", d.scale, 0, lo_open=True, none_ok=True)
    if d.homography is not None and d.scale is not None:
        raise UserError("data.homography and data.scale both convert pixels: give one")
    if not SCENE_NAME.fullmatch(cfg.scene):
        raise UserError(f"scene {cfg.scene!r} is not a folder name (letters, digits, '_', '-', "
                         f"'.'; the ETH/UCY scenes: {', '.join(SCENES)})")
    m, t = cfg.model, cfg.train
    if m.variant not in VARIANTS:
        raise UserError(f"unknown model variant {m.variant!r}; expected one of "
                         f"{tuple(VARIANTS)}")
    if m.reshape not in ("reference", "transpose"):
        raise UserError(f"model.reshape must be 'reference' or 'transpose', got {m.reshape!r}")
    if m.bn_stats not in ("window", "batch"):
        raise UserError(f"model.bn_stats must be 'window' or 'batch', got {m.bn_stats!r}")
    if m.bn_scale_init not in ("ones", "uniform"):
        raise UserError("model.bn_scale_init must be 'ones' or 'uniform', got "
                         f"{m.bn_scale_init!r}")
    if m.attn_act not in ("inner", "block"):
        raise UserError(f"model.attn_act must be 'inner' or 'block', got {m.attn_act!r}")
    if m.spatial_norm not in ("bn", "residual", "layer"):
        raise UserError("model.spatial_norm must be 'bn', 'residual' or 'layer', got "
                         f"{m.spatial_norm!r}")
    if t.mmd_form not in ("squared", "unsquared"):
        raise UserError(f"train.mmd_form must be 'squared' or 'unsquared', got {t.mmd_form!r}")
    _range("train.augment_speed", t.augment_speed, 1.0)
    if t.batching not in ("bucketed", "mixed", "iid"):
        raise UserError("train.batching must be 'bucketed', 'mixed' or 'iid', got "
                         f"{t.batching!r}")
    if t.bn_eval not in ("running", "recompute"):
        raise UserError(f"train.bn_eval must be 'running' or 'recompute', got {t.bn_eval!r}")
    if (t.bn_eval == "recompute" or t.also_recompute) and m.bn_stats != "window":
        raise UserError("train.bn_eval = 'recompute' needs model.bn_stats = 'window'")
    if t.micro_nodes < 1 or t.bn_eval_windows < 1:
        raise UserError("train.micro_nodes and train.bn_eval_windows must be >= 1")
    if t.batching == "iid" and m.bn_stats != "window":
        raise UserError("train.batching = 'iid' needs model.bn_stats = 'window'")
    if t.packing not in ("buckets", "rows"):
        raise UserError(f"train.packing must be 'buckets' or 'rows', got {t.packing!r}")
    w = list(pack_widths(cfg))
    if not w or w != sorted(set(w)) or w[0] < 1 or w[-1] > t.micro_nodes:
        raise UserError("train.pack_widths must be positive, strictly increasing and at most "
                         f"train.micro_nodes (got {w})")
    for name in ("buckets", "eval_buckets"):
        v = list(getattr(cfg.data, name))
        if not v or v != sorted(set(v)) or v[0] < 1:
            raise UserError(f"data.{name} must be positive and strictly increasing (got {v})")


def pack_widths(cfg: Config) -> tuple[int, ...]:
    """The row widths of packed micro-batches: ``train.pack_widths``, or the variant's."""
    w = cfg.train.pack_widths
    return tuple(VARIANTS[cfg.model.variant].pack_widths) if w is None else tuple(w)


def run_data_config(cfg: Config) -> DataConfig:
    """The data config a trained run is evaluated with: the defaults (as ``bin/eval.py``
    uses them) with the run's window lengths, ``min_peds`` and data conversion (pixels,
    frame rate)."""
    d = cfg.data
    return dataclasses.replace(DataConfig(), obs_len=d.obs_len, pred_len=d.pred_len,
                               min_peds=d.min_peds, homography=d.homography, scale=d.scale,
                               frame_step=d.frame_step)
