"""Predictions for the pedestrians of one scene moment: the Python API behind bin/predict.py.

    from kagt_jax.evaluation.predict import Predictor
    p = Predictor.from_released("zara1")            # or Predictor.from_run("results/runs/x")
    out = p.predict(observed, samples=20, key=jax.random.key(0))
    out.samples   # [K, N, 12, 2] sampled future positions (metres)

``observed`` is ``[N, T, 2]``: the positions of N pedestrians (0.4 s apart, oldest first;
NaN where one was not seen; the last 8 are used, ``kagt_jax.evaluation.histories``), given in
any order (``canonical_order``). ``predict_batch`` takes ``[B, N, 8, 2]`` with a mask ``[B, N]``.
Inputs are padded to a bucket of pedestrians (``buckets``) and a power-of-two batch, so a new
N reuses a compiled shape; padded slots never change the real pedestrians' outputs. Sampling
is the evaluation's (``kagt_jax.model.sampling.pedestrian_noise``): pedestrian ``j`` of batch
entry ``b`` draws from ``fold_in(fold_in(key, b), j)``, so ``predict(..., order="given")`` on
a test window gives the samples ``bin/eval.py`` scores for it when given the same key and
window index (``window_ids``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass

import jax
import numpy as np

from kagt_jax.config import ModelConfig
from kagt_jax.data.batching import bucket_size
from kagt_jax.data.loading import displacements
from kagt_jax.errors import UserError
from kagt_jax.evaluation.histories import prepare, radius_groups, resample
from kagt_jax.evaluation.sources import (
    PRETRAINED,
    parse_pretrained,
    pretrained_run,
    pretrained_sample_set,
)
from kagt_jax.model.network import forward, gaussian_params, model_of
from kagt_jax.model.rng import stream
from kagt_jax.model.sample_set import SetConfig, sample_set
from kagt_jax.model.sampling import mean_trajectory, sample_trajectories
from kagt_jax.model.weights import RELEASED, WeightsError, parse_weights_spec, released_source
from kagt_jax.registry import cached_by_declarations
from kagt_jax.training.rundir import load_run_variables

PREDICT_BUCKETS = (4, 8, 16, 32, 64)


@dataclass
class Prediction:
    """The outputs for N pedestrians (``B`` leading with ``predict_batch``).

    ``samples [K, N, 12, 2]`` positions in the caller's frame (float64: the model works
    relative to the scene's centre in float32, and the centre is added back in float64);
    ``mean [N, 12, 2]`` the mean-displacement trajectory (the K = 1 protocol); per future
    step the bivariate Gaussian of the *displacement* from the previous position:
    ``mu [N, 12, 2]``, ``sigma [N, 12, 2]``, ``rho [N, 12]``; ``ids [N]`` the caller's
    pedestrian ids when given to ``predict`` (else None).
    """

    samples: np.ndarray
    mean: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    rho: np.ndarray
    # ``predict`` only: each pedestrian's ``histories.STATUSES`` entry ("ok", "padded", ...);
    # a pedestrian that is not forecast has NaN outputs
    status: np.ndarray | None = None
    step_s: float = 0.4  # seconds between steps (the shipped models': 2.5 fps)
    ids: np.ndarray | None = None

    @property
    def joint(self) -> np.ndarray:
        """``[..., K, 12, N, 2]``: sample k of every pedestrian as one scene (the joint view a
        collision check reads; a set model's samples are paired across pedestrians only where
        its ``SetConfig.assign`` says so)."""
        return np.swapaxes(self.samples, -3, -2)

    @property
    def times(self) -> np.ndarray:
        """``[12]`` seconds after the last observed position of each future step."""
        return self.step_s * np.arange(1, self.mean.shape[-2] + 1)

    @property
    def spread(self) -> np.ndarray:
        """``[..., N, 12, 2]`` the samples' own standard deviation of x and y per step: what
        the K samples say about the uncertainty (for a learned set, ``sigma`` is its
        backbone's Gaussian, not its samples'). The K samples are equally weighted."""
        return np.std(self.samples, axis=-4)

    def to_dict(self, decimals: int = 4) -> dict:
        r = lambda a: np.round(np.asarray(a, np.float64), decimals).tolist()
        d = {"samples": r(self.samples), "mean": r(self.mean), "mu": r(self.mu),
             "sigma": r(self.sigma), "rho": r(self.rho), "times": r(self.times),
             "spread": r(self.spread)}
        if self.status is not None:
            d["status"] = [str(x) for x in self.status]
        if self.ids is not None:
            d["ids"] = [int(x) for x in self.ids]
        return d


def _local(obs: np.ndarray, mask: np.ndarray):
    """``obs [B, obs_len, N, 2]`` float64 (zeros where ``mask [B, N]`` is 0) -> ``(pos, rel,
    origin)``: float32 positions relative to each entry's origin ``[B, 2]`` (the mean of its
    real pedestrians' last observed positions, as ``Split.origin``) and the displacements
    (``rel[:, 0] = 0``), both formed in float64 as the data pipeline forms them, so the
    outputs do not depend on where the caller's frame has its origin."""
    n = np.maximum(mask.sum(axis=1), 1.0)[:, None]
    origin = (obs[:, -1] * mask[:, :, None]).sum(axis=1) / n  # [B, 2]
    rel = np.zeros_like(obs)
    rel[:, 1:] = displacements(obs.transpose(0, 2, 1, 3)).transpose(0, 2, 1, 3)
    m = mask[:, None, :, None]
    pos = (obs - origin[:, None, None]) * m
    return pos.astype(np.float32), (rel * m).astype(np.float32), origin


@functools.cache
def _default_key():
    """``predict``'s default key, derived once (an eager ``fold_in`` costs a millisecond a
    call)."""
    return stream(0, "predict")


@cached_by_declarations(16)
def _predict_fn(model_cfg: ModelConfig, samples: int, obs_len: int, pred_len: int):
    model = model_of(model_cfg, pred_len)

    @jax.jit
    def fn(variables, pos, rel, mask, key, ids, slots):
        out = forward(model.apply, variables, pos, rel, mask, obs_len)  # [B, T, N, 5]
        last = pos[:, -1]
        # the evaluation's mc draws, each slot's stream numbered by slots: [K, B, T, N, 2]
        smp = sample_trajectories(key, out, last, samples, ids, slots=slots)
        mu, sigma, rho = gaussian_params(out)
        return (smp.transpose(1, 0, 3, 2, 4), mean_trajectory(out, last).transpose(0, 2, 1, 3),
                mu.transpose(0, 2, 1, 3), sigma.transpose(0, 2, 1, 3), rho.transpose(0, 2, 1))

    return fn


@cached_by_declarations(8)
def _predict_set_fn(model_cfg: ModelConfig, set_cfg: SetConfig, samples: int, pred_len: int):
    """As ``_predict_fn`` with a learned sample set: its first ``samples`` tracks, and its
    sample 0 (trained as the mean) as ``mean``."""
    model = model_of(model_cfg, pred_len)

    @jax.jit
    def fn(variables, set_vars, pos, rel, mask, key, ids, slots):
        smp, out = sample_set(model, variables, set_vars, rel, mask, pos, set_cfg)
        mu, sigma, rho = gaussian_params(out)
        return (smp[:samples].transpose(1, 0, 3, 2, 4), smp[0].transpose(0, 2, 1, 3),
                mu.transpose(0, 2, 1, 3), sigma.transpose(0, 2, 1, 3), rho.transpose(0, 2, 1))

    return fn


def check_ids(ids, n: int) -> np.ndarray:
    """The caller's pedestrian ids as ``int32 [n]``, or a ``UserError`` that says what is
    wrong (length, not whole, out of ``[0, 2**31)``, repeated)."""
    a = np.asarray(ids)
    if a.shape != (n,):
        raise UserError(f"ids must be one per pedestrian, [N] = [{n}] (got shape {a.shape})")
    if a.dtype.kind not in "iuf" or (a.dtype.kind == "f" and not np.all(np.mod(a, 1) == 0)):
        raise UserError("ids must be whole numbers (the caller's pedestrian ids)")
    if n and (a.min() < 0 or a.max() >= 2**31):
        raise UserError(f"ids must lie in [0, 2**31) (got {a.min():g} .. {a.max():g})")
    a = a.astype(np.int64).astype(np.int32)
    u, c = np.unique(a, return_counts=True)
    if (c > 1).any():
        raise UserError(f"ids must be unique (repeated: {', '.join(map(str, u[c > 1][:5]))})")
    return a


def canonical_order(filled: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """The order ``Predictor.predict`` feeds pedestrians in: the forecast ones first, by their
    last position (x, then y), ties by the rest of their history; ``filled [N, T, 2]``,
    ``ok [N]`` as ``histories.prepare`` gives them. A permutation ``[N]``, the same for any
    order of the same pedestrians (positions rounded to 0.1 mm, as the model sees them)."""
    h = np.round(filled[:, ::-1].reshape(len(ok), -1), 4)  # the last position first
    return np.lexsort([*h.T[::-1], ~ok])


class Predictor:
    """A trained model (a run folder or the released weights) that predicts futures;
    with ``sample_set = (set_vars, SetConfig)`` its samples are the learned sample set's
    (``kagt_jax.model.sample_set``: deterministic, at most ``SetConfig.k`` of them)."""

    def __init__(self, model_cfg: ModelConfig, variables: dict, name: str = "model",
                 obs_len: int = 8, pred_len: int = 12,
                 buckets: tuple[int, ...] = PREDICT_BUCKETS, sample_set=None):
        self.model_cfg, self.variables, self.name = model_cfg, variables, name
        self.obs_len, self.pred_len, self.buckets = obs_len, pred_len, tuple(buckets)
        self.sample_set = sample_set

    @classmethod
    def from_run(cls, path: str | os.PathLike, **kw) -> Predictor:
        """The best checkpoint of a training run or a committed ``results/runs/<name>``."""
        from pathlib import Path

        cfg, variables = load_run_variables(path)
        return cls(cfg.model, variables, name=Path(path).resolve().name,
                   obs_len=cfg.data.obs_len, pred_len=cfg.data.pred_len, **kw)

    @classmethod
    def from_released(cls, scene: str, weights_dir=None, **kw) -> Predictor:
        """The released Social-STGCNN model trained without ``scene`` (one of ETH/UCY)."""
        name, source = released_source(f"{RELEASED}:{scene}", weights_dir)
        model_cfg, variables = source(scene)
        return cls(model_cfg, variables, name=name, **kw)

    @classmethod
    def from_spec(cls, spec: str, weights_dir=None, **kw) -> Predictor:
        """``social-stgcnn:SCENE``, a pretrained model with its scene (``kagt:SCENE``, ...:
        the committed run that held SCENE out) or a run folder path."""
        named = parse_pretrained(spec)
        if named is not None:
            name, scene = named
            if scene is None:
                raise WeightsError(f"predicting needs one model: --weights {name}:SCENE "
                                   f"(e.g. {name}:zara1, the run trained without zara1)")
            run = pretrained_run(name, scene)
            if PRETRAINED[name].sample_set:
                kw = {**kw, "sample_set": pretrained_sample_set(name, run)}
            p = cls.from_run(run, **kw)
            p.name = spec
            return p
        if spec.startswith("social-stgcnn"):
            scene = parse_weights_spec(spec)
            if scene is None:
                raise WeightsError("predicting needs one model: --weights social-stgcnn:SCENE "
                                   "(e.g. social-stgcnn:zara1)")
            return cls.from_released(scene, weights_dir, **kw)
        return cls.from_run(spec, **kw)

    def warmup(self, max_pedestrians: int, samples: int = 20) -> list[int]:
        """Compile ahead every program ``predict`` needs for up to ``max_pedestrians``
        pedestrians and ``samples`` samples (one per padded size: the buckets up to the one
        that holds ``max_pedestrians``), so that no later ``predict`` of that many compiles.
        With the persistent compile cache on (``kagt_jax.runtime.enable_compile_cache``) a
        later process reads them from disk. Returns the padded sizes compiled."""
        if max_pedestrians < 1:
            raise UserError(f"max_pedestrians must be >= 1 (got {max_pedestrians})")
        top = bucket_size(max_pedestrians, self.buckets)
        sizes = sorted({bucket_size(n, self.buckets) for n in (*self.buckets, top) if n <= top})
        walk = np.cumsum(np.full((self.obs_len, 2), 0.4), axis=0)
        for n in sizes:
            self.predict(walk[None] + np.arange(n)[:, None, None], samples)
        return sizes

    def predict(self, observed, samples: int = 20, key=None, window_id: int = 0,
                pad: str = "cv", order: str = "canonical", dt: float = 0.4,
                ids=None, radius: float | None = None,
                pair: bool | int | None = None) -> Prediction:
        """``observed [N, T, 2]`` (oldest first, NaN where a pedestrian was not seen; the last
        ``obs_len`` steps are used, a shorter history is unseen before its start) ->
        ``Prediction`` with ``samples [K, N, 12, 2]`` and each pedestrian's ``status``
        (``kagt_jax.evaluation.histories``): a newcomer seen at least twice up to now is
        padded backwards (``pad``: ``"cv"``, at its first velocity, or ``"repeat"``); one
        seen fewer than twice, lost at the last step or with a hole in its history gets NaN
        outputs and is left out of the others' graph. ``order="canonical"`` (the default)
        feeds the model the pedestrians sorted by their histories (``canonical_order``), so
        that the answers do not depend on the order they are given in (the TXP-CNN convolves
        over the pedestrian index, and each slot draws its own noise); ``"given"`` keeps the
        caller's order (what ``bin/eval.py`` scores for a window in its file's order).
        ``dt``: the seconds between the given positions (10 Hz: 0.1); they are resampled to
        the model's 0.4 s steps first (``histories.resample``); the outputs keep 0.4 s.
        ``ids [N]``: the caller's pedestrian ids (whole numbers in ``[0, 2**31)``, unique):
        returned with the outputs, and each pedestrian draws its samples from the stream of
        its id, so a person keeps its noise from tick to tick whoever else comes and goes
        (without ids, the stream of its place in ``canonical_order``). ``radius`` (m): only
        pedestrians linked by neighbours closer than this at the last step share a graph
        (``histories.radius_groups``); each group is forecast as a scene of its own, so
        someone far away changes nothing (None: everyone in one graph, as in training).
        ``pair`` (learned-set models): pair the samples across pedestrians so the joint
        scenes collide less (``SetConfig.assign``), or not (faster for a crowd, the same
        per-pedestrian samples in another order); a number M: pair, counting each one's
        collisions with its M nearest others only (``assign_near``: cheap for a crowd);
        None: as the model is served."""
        if ids is not None:
            ids = check_ids(ids, len(np.asarray(observed)))
        if dt != 0.4:
            observed = resample(observed, dt)
        filled, ok, status = prepare(observed, self.obs_len, pad)  # float64: 1e4 m keeps 1 mm
        if order not in ("canonical", "given"):
            raise UserError(f"order must be 'canonical' or 'given' (got {order!r})")
        perm = canonical_order(filled, ok) if order == "canonical" else np.arange(len(ok))
        if radius is None:
            groups, wids = [perm], [window_id]
        else:
            if not radius > 0:
                raise UserError(f"radius must be > 0 m (got {radius})")
            fore = perm[ok[perm]]
            lab = radius_groups(filled[fore, -1], float(radius))
            groups = [fore[lab == g] for g in range(lab.max() + 1 if len(lab) else 0)] \
                or [perm]  # nobody to forecast: one masked scene, NaN for all
            # with ids each pedestrian's stream is its own; else each group its own window
            wids = [window_id if ids is not None else window_id + g for g in range(len(groups))]
        width = max(len(g) for g in groups)
        obs = np.zeros((len(groups), width, self.obs_len, 2))
        msk = np.zeros((len(groups), width), np.float32)
        pid = np.zeros((len(groups), width), np.int64)
        for g, idx in enumerate(groups):
            obs[g, :len(idx)], msk[g, :len(idx)] = filled[idx], ok[idx]
            pid[g, :len(idx)] = ids[idx] if ids is not None else np.arange(len(idx))
        p = self.predict_batch(obs, msk, samples, key, window_ids=wids,
                               ped_ids=None if ids is None and radius is None else pid,
                               pair=pair)
        n = len(ok)
        out = [np.full((samples, n, self.pred_len, 2), np.nan, p.samples.dtype)] + [
            np.full((n,) + a.shape[2:], np.nan, a.dtype) for a in (p.mean, p.mu, p.sigma, p.rho)]
        for g, idx in enumerate(groups):
            out[0][:, idx] = p.samples[g][:, :len(idx)]
            for a, b in zip(out[1:], (p.mean, p.mu, p.sigma, p.rho), strict=True):
                a[idx] = b[g][:len(idx)]
        bad = ~ok
        out[0][:, bad] = np.nan
        for a in out[1:]:
            a[bad] = np.nan
        return Prediction(*out, status=status, ids=ids)

    def predict_batch(self, observed, mask=None, samples: int = 20, key=None,
                      window_ids=None, ped_ids=None, pair: bool | int | None = None) -> Prediction:
        """``observed [B, N, obs_len, 2]``, ``mask [B, N]`` (1 = real; default all) ->
        ``Prediction`` with a leading ``B`` (``samples [B, K, N, 12, 2]``); the outputs of
        masked slots are zeros. ``window_ids [B]``: the sampling streams (default 0..B-1);
        ``ped_ids [B, N]``: each pedestrian's stream within its window (default its slot);
        ``pair``: as ``predict``'s."""
        obs = np.asarray(observed, np.float64)
        if obs.ndim != 4 or obs.shape[2:] != (self.obs_len, 2):
            raise UserError(f"observed must be [B, N, {self.obs_len}, 2] (got {obs.shape})")
        if samples < 1:
            raise UserError(f"samples must be >= 1 (got {samples})")
        if not np.isfinite(obs).all():
            raise UserError("observed holds NaN or infinite values")
        B, N = obs.shape[:2]
        mask = np.ones((B, N), np.float32) if mask is None else np.asarray(mask, np.float32)
        if mask.shape != (B, N):
            raise UserError(f"mask must be [B, N] = {(B, N)} (got {mask.shape})")
        n_pad = bucket_size(N, self.buckets)
        b_pad = 1 << (B - 1).bit_length()
        world = np.zeros((b_pad, self.obs_len, n_pad, 2), np.float64)
        # To 0.1 mm, as the data pipeline rounds a file's positions (data.windows): the
        # Social-STGCNN kernel 1/||rel_i - rel_j|| is 0 for equal displacements and 4e6 for
        # ones 2.4e-7 apart, so the displacements must be formed from the same numbers for a
        # prediction to equal the evaluation's (tests/lib/test_own_data.py).
        world[:B, :, :N] = np.round(obs.transpose(0, 2, 1, 3), 4)
        m = np.zeros((b_pad, n_pad), np.float32)
        m[:B, :N] = mask
        pos, rel, origin = _local(world, m)
        ids = np.arange(b_pad, dtype=np.int32)
        if window_ids is not None:
            ids[:B] = np.asarray(window_ids, np.int32)
        slots = np.broadcast_to(np.arange(n_pad, dtype=np.int32), (b_pad, n_pad)).copy()
        if ped_ids is not None:
            pid = np.asarray(ped_ids)
            if pid.shape != (B, N):
                raise UserError(f"ped_ids must be [B, N] = {(B, N)} (got {pid.shape})")
            slots[:B, :N] = pid
        key = _default_key() if key is None else key
        if self.sample_set is not None:
            set_vars, set_cfg = self.sample_set
            if pair is not None:  # True / False, or a number: pair with that many nearest
                near = 0 if isinstance(pair, bool | np.bool_) else int(pair)
                set_cfg = dataclasses.replace(set_cfg, assign=bool(pair), assign_near=near)
            if samples > set_cfg.k:
                raise UserError(f"the learned sample set has {set_cfg.k} samples (asked for "
                                 f"{samples})")
            fn = _predict_set_fn(self.model_cfg, set_cfg, int(samples), self.pred_len)
            outs = jax.device_get(fn(self.variables, set_vars, pos, rel, m, key, ids, slots))
        else:
            fn = _predict_fn(self.model_cfg, int(samples), self.obs_len, self.pred_len)
            outs = jax.device_get(fn(self.variables, pos, rel, m, key, ids, slots))
        keep = mask[:, :, None, None]
        smp, mean, mu, sigma, rho = (np.asarray(a)[:B] for a in outs)
        o = origin[:B, None, None]  # positions go back to the caller's frame, in float64
        return Prediction((smp[:, :, :N] + o[:, None]) * keep[:, None],
                          (mean[:, :N] + o) * keep, mu[:, :N] * keep,
                          sigma[:, :N] * keep, rho[:, :N] * mask[:, :, None])


# scene_moment lives in kagt_jax.evaluation.moments; kept importable from here
from kagt_jax.evaluation.moments import SceneMoment, scene_moment  # noqa: E402

__all__ = ["Prediction", "Predictor", "SceneMoment", "canonical_order", "check_ids",
           "scene_moment"]
