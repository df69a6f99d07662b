"""What evaluation runs for each kind of *source*: one dispatch, ``source_program``.

A source is a baseline name (``BASELINES``: ``"linear"``, ``"cv"``), a ``SampledCV`` (the
sampled constant-velocity baseline), a ``Calibrated`` or ``SampleSetSource`` wrapper, or a
model: ``(ModelConfig, variables)`` or ``scene -> (ModelConfig, variables)``.
``source_program(source, opts)`` returns a ``Program``: ``errors(batch, ids)`` (per-pedestrian
``[B, N]`` and per-window ``[B]`` arrays: best-of-K, K = 1, the asked ``METRICS``, the NLL of a
model) and ``kde(batch, ids)`` (``{"kde_nll": [B, N]}`` from the source's own draw of
``opts.kde_samples``; None when not asked). A new kind of source is one
``@source_program.register`` (``functools.singledispatch``); ``evaluate.evaluate_split``
never branches on the kind.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import ModelConfig
from kagt_jax.errors import UserError
from kagt_jax.evaluation.baselines import (
    BASELINES,
    constant_velocity,
    cv_fan,
    sampled_constant_velocity,
)
from kagt_jax.evaluation.categories import categorize
from kagt_jax.evaluation.metrics import METRICS, kde_nll_per_ped, pedestrian_errors
from kagt_jax.model.losses import gaussian_nll
from kagt_jax.model.network import forward, model_of
from kagt_jax.model.sample_set import SetConfig, sample_set
from kagt_jax.model.sampling import SAMPLERS, mean_trajectory, sample_trajectories, sobol_base
from kagt_jax.registry import cached_by_declarations


@dataclass(frozen=True)
class ProgramOptions:
    """How a split is scored: ``samples`` (K), the scene (for per-scene sources), the
    sampling keys (``key`` for the K samples, ``kde_key`` for KDE-NLL's own draw of
    ``kde_samples``; 0: no KDE-NLL), the ``metrics`` (names of ``METRICS``) and the sampler
    settings of models (``sampler``, ``sampler_seed``, ``coherence``, ``tau``)."""

    samples: int
    obs_len: int
    pred_len: int
    key: object
    kde_key: object
    metrics: tuple = tuple(METRICS)
    kde_samples: int = 0
    scene: str | None = None
    sampler: str = "mc"
    sampler_seed: int = 0
    coherence: float = 1.0
    tau: float = 1.0


class Program(NamedTuple):
    errors: Callable  # (batch, ids) -> {name: [B, N] or [B]}
    kde: Callable | None  # (batch, ids) -> {"kde_nll": [B, N]}, or None


def _errors(pred, mean, pos, mask, obs_len: int, metrics):
    """Best-of-K errors and ``metrics`` of ``pred``, the K = 1 errors of ``mean`` and the
    ground-truth category of each pedestrian (``[B, N]`` arrays)."""
    gt = pos[:, obs_len:]
    errs = pedestrian_errors(pred, gt, mask, mean, metrics)
    e1 = pedestrian_errors(mean[None], gt, mask, metrics=())
    errs["mean_ade"], errs["mean_fde"] = e1["ade"], e1["fde"]
    errs["category"] = categorize(pos, mask, obs_len)
    return errs


def _base(sampler: str, samples: int, dims: int, seed: int):
    """The sampler's fixed base points ``[samples, dims]`` (zeros when it needs none)."""
    if SAMPLERS[sampler].needs_base:
        return sobol_base(samples, dims, seed)
    return np.zeros((samples, dims), np.float32)


@functools.singledispatch
def source_program(source, opts: ProgramOptions) -> Program:
    """A model: ``(ModelConfig, variables)`` or ``scene -> (ModelConfig, variables)``."""
    model_cfg, variables = source(opts.scene) if callable(source) else source
    o = opts
    fwd = _forward_program(model_cfg, o.obs_len, o.pred_len)
    score = _score_program(o.samples, o.obs_len, o.sampler, float(o.coherence), o.metrics)
    base = _base(o.sampler, o.samples, 2 * o.pred_len, o.sampler_seed)
    t = jnp.float32(o.tau)
    kde_score = None
    if o.kde_samples:
        kde_score = _kde_score_program(o.kde_samples, o.obs_len, o.sampler, float(o.coherence))
        kbase = _base(o.sampler, o.kde_samples, 2 * o.pred_len, o.sampler_seed)

    def errors(b, ids):
        out = fwd(variables, b.pos, b.rel, b.mask)
        errs = score(out, b.pos, b.rel, b.mask, o.key, ids, base, t)
        if kde_score is not None:  # KDE-NLL from its own draw, of the same forward pass
            errs = {**errs, **kde_score(out, b.pos, b.mask, o.kde_key, ids, kbase, t)}
        return errs

    return Program(errors, None)


# A model's evaluation is two programs: its forward pass (one per model config and batch
# shape) and the scoring of its Gaussians (sampling, metrics, NLL: one per batch shape and
# scoring options, whichever model made them). The scoring is most of the compilation and
# is shared by every model of an evaluation (docs/decisions.md, "Evaluation programs and
# committed operands").

@cached_by_declarations(32)
def _forward_program(model_cfg: ModelConfig, obs_len: int, pred_len: int):
    """``fwd(variables, pos [B, T, N, 2], rel, mask [B, N]) -> out [B, pred_len, N, 5]``."""
    model = model_of(model_cfg, pred_len)

    @jax.jit
    def fwd(variables, pos, rel, mask):
        return forward(model.apply, variables, pos, rel, mask, obs_len)

    return fwd


@cached_by_declarations(32)
def _score_program(samples: int, obs_len: int, sampler: str = "mc", coherence: float = 1.0,
                   metrics: tuple = tuple(METRICS)):
    """``score(out, pos, rel, mask, key, ids, base, tau) -> errors``: best-of-``samples``
    and K = 1 errors, ``metrics`` and the test NLL of a model's output ``out``."""

    @jax.jit
    def score(out, pos, rel, mask, key, ids, base, tau):
        last = pos[:, obs_len - 1]
        smp = sample_trajectories(key, out, last, samples, ids, sampler, base, coherence, tau)
        errs = _errors(smp, mean_trajectory(out, last), pos, mask, obs_len, metrics)
        # The test NLL of the true future displacements under the predicted Gaussians (mean
        # over the steps): a likelihood, which best-of-K cannot game.
        errs["nll"] = jnp.mean(gaussian_nll(out, rel[:, obs_len:]), axis=1) * mask
        return errs

    return score


@cached_by_declarations(8)
def _kde_score_program(kde_samples: int, obs_len: int, sampler: str, coherence: float):
    """``score(out, pos, mask, key, ids, base, tau) -> {"kde_nll": [B, N]}``."""

    @jax.jit
    def score(out, pos, mask, key, ids, base, tau):
        smp = sample_trajectories(key, out, pos[:, obs_len - 1], kde_samples, ids, sampler,
                                  base, coherence, tau)
        return {"kde_nll": kde_nll_per_ped(smp, pos[:, obs_len:], mask)}

    return score


# ----------------------------------------------------------------------------- baselines

@source_program.register
def _(source: str, opts: ProgramOptions) -> Program:
    """A deterministic baseline of ``BASELINES``: one future, K = 1 and best-of-K alike; no
    density (its KDE-NLL is NaN)."""
    step = _baseline_step(source, opts.obs_len, opts.metrics)
    kde = None
    if opts.kde_samples:
        kde = lambda b, ids: {"kde_nll": np.full(b.mask.shape, np.nan, np.float32)}
    return Program(lambda b, ids: step(b.pos, b.mask), kde)


@cached_by_declarations(8)
def _baseline_step(name: str, obs_len: int, metrics: tuple = tuple(METRICS)):
    fn = BASELINES[name].fn

    @jax.jit
    def step(pos, mask):
        pred = fn(pos[:, :obs_len], pos.shape[1] - obs_len)
        return _errors(pred[None], pred, pos, mask, obs_len, metrics)

    return step


@dataclass(frozen=True)
class _Spreads:
    """A baseline with two spreads: one pair for every scene or ``{scene: pair}``."""

    spreads: object

    def for_scene(self, scene):
        sp = self.spreads
        return tuple(sp[scene]) if isinstance(sp, dict) else tuple(sp)


@dataclass(frozen=True)
class SampledCV(_Spreads):
    """The sampled constant-velocity baseline as an evaluation source
    (``baselines.sampled_constant_velocity``): ``spreads`` is one ``(heading_sd, speed_sd)``
    for every scene or ``{scene: (heading_sd, speed_sd)}`` (``tune_sampled_cv``)."""


@source_program.register
def _(source: SampledCV, opts: ProgramOptions) -> Program:
    h, sp = (jnp.float32(v) for v in source.for_scene(opts.scene))
    o = opts
    step = _scv_step(o.samples, o.obs_len, o.pred_len, o.metrics)
    kde = None
    if o.kde_samples:
        kstep = _kde_scv_step(o.kde_samples, o.obs_len, o.pred_len)
        kde = lambda b, ids: kstep(b.pos, b.mask, o.kde_key, ids, h, sp)
    return Program(lambda b, ids: step(b.pos, b.mask, o.key, ids, h, sp), kde)


def _scv_draw(pos, key, ids, k, obs_len, pred_len, h, sp):
    return sampled_constant_velocity(key, pos[:, :obs_len], ids, k, pred_len, h, sp)


@cached_by_declarations(8)
def _scv_step(samples: int, obs_len: int, pred_len: int, metrics: tuple = tuple(METRICS)):
    @jax.jit
    def step(pos, mask, key, ids, heading_sd, speed_sd):
        pred = _scv_draw(pos, key, ids, samples, obs_len, pred_len, heading_sd, speed_sd)
        return _errors(pred, constant_velocity(pos[:, :obs_len], pred_len), pos, mask,
                       obs_len, metrics)

    return step


@cached_by_declarations(8)
def _kde_scv_step(kde_samples: int, obs_len: int, pred_len: int):
    @jax.jit
    def step(pos, mask, key, ids, heading_sd, speed_sd):
        smp = _scv_draw(pos, key, ids, kde_samples, obs_len, pred_len, heading_sd, speed_sd)
        return {"kde_nll": kde_nll_per_ped(smp, pos[:, obs_len:], mask)}

    return step


@dataclass(frozen=True)
class CVFan(_Spreads):
    """A fan of K constant-velocity tracks as an evaluation source (``baselines.cv_fan``):
    ``spreads`` is one ``(heading_max, speed_step)`` for every scene or ``{scene: ...}``
    (``tune_cv_fan``). Deterministic: its K = 1 prediction is plain constant velocity, its
    KDE-NLL the KDE over its own K tracks (as the learned set's)."""


@source_program.register
def _(source: CVFan, opts: ProgramOptions) -> Program:
    h, sp = (jnp.float32(v) for v in source.for_scene(opts.scene))
    o = opts
    step = _fan_step(o.samples, o.obs_len, o.pred_len, o.metrics, bool(o.kde_samples))
    return Program(lambda b, ids: step(b.pos, b.mask, h, sp), None)


@cached_by_declarations(8)
def _fan_step(samples: int, obs_len: int, pred_len: int, metrics: tuple, kde: bool):
    @jax.jit
    def step(pos, mask, heading_max, speed_step):
        pred = cv_fan(pos[:, :obs_len], samples, pred_len, heading_max, speed_step)
        errs = _errors(pred, constant_velocity(pos[:, :obs_len], pred_len), pos, mask,
                       obs_len, metrics)
        if kde:
            errs["kde_nll"] = kde_nll_per_ped(pred, pos[:, obs_len:], mask)
        return errs

    return step


# ----------------------------------------------------------------------------- wrappers

@dataclass(frozen=True)
class ModelWrapper:
    """A model source with something added per scene: ``source`` is ``(ModelConfig,
    variables)`` or ``scene -> (ModelConfig, variables) | None``."""

    source: object

    def model(self, scene):
        return self.source(scene) if callable(self.source) else self.source

    def __call__(self, scene):  # the model of ``scene`` (None: no model for it)
        return self.model(scene)


@dataclass(frozen=True)
class Calibrated(ModelWrapper):
    """A model source scored with per-scene sampling settings (tau and coherence chosen on
    each run's val split, ``kagt_jax.evaluation.calibration``).

    ``source``: ``(ModelConfig, variables)`` or ``scene -> (ModelConfig, variables) | None``;
    ``choice``: ``{scene: {"sampler": str, "tau": float, "coherence": float}}`` or one such
    dict for every scene."""

    choice: dict

    def for_scene(self, scene) -> dict:
        c = self.choice
        c = c[scene] if scene in c else c
        return {"sampler": c.get("sampler", "mc"), "tau": float(c.get("tau", 1.0)),
                "coherence": float(c.get("coherence", 1.0))}


@source_program.register
def _(source: Calibrated, opts: ProgramOptions) -> Program:
    opts = dataclasses.replace(opts, **source.for_scene(opts.scene))
    return source_program(source.model(opts.scene), opts)


@dataclass(frozen=True)
class SampleSetSource(ModelWrapper):
    """A frozen model with its learned sample set (``kagt_jax.model.sample_set``; the ``set``
    sampler) as an evaluation source. ``source``: as for models; ``sets``: ``(set_vars,
    SetConfig)`` or ``scene -> (set_vars, SetConfig) | None``. Best-of-K takes the set's first
    K samples (K at most its size), K = 1 its sample 0, KDE-NLL the KDE over its samples."""

    sets: object

    def set_for(self, scene):
        return self.sets(scene) if callable(self.sets) else self.sets


@source_program.register
def _(source: SampleSetSource, opts: ProgramOptions) -> Program:
    model_cfg, variables = source.model(opts.scene)
    set_vars, set_cfg = source.set_for(opts.scene)
    if opts.samples > set_cfg.k:
        raise UserError(f"the learned sample set has {set_cfg.k} samples; asked for "
                         f"best of {opts.samples}")
    step = _set_step(model_cfg, set_cfg, opts.samples, opts.obs_len, opts.pred_len,
                     opts.metrics, bool(opts.kde_samples))
    return Program(lambda b, ids: step(variables, set_vars, b.pos, b.rel, b.mask), None)


@cached_by_declarations(8)
def _set_step(model_cfg: ModelConfig, set_cfg: SetConfig, samples: int, obs_len: int,
              pred_len: int, metrics: tuple, kde: bool):
    model = model_of(model_cfg, pred_len)

    @jax.jit
    def step(variables, set_vars, pos, rel, mask):
        smp, out = sample_set(model, variables, set_vars, rel[:, :obs_len], mask,
                              pos[:, :obs_len], set_cfg)
        errs = _errors(smp[:samples], smp[0], pos, mask, obs_len, metrics)
        errs["nll"] = jnp.mean(gaussian_nll(out, rel[:, obs_len:]), axis=1) * mask
        if kde:  # the KDE over the set's own samples, in the same call
            errs["kde_nll"] = kde_nll_per_ped(smp, pos[:, obs_len:], mask)
        return errs

    return step


__all__ = ["CVFan", "Calibrated", "ModelWrapper", "Program", "ProgramOptions",
           "SampleSetSource", "SampledCV", "source_program"]
