"""What the learned set's two fits share (``kagt_jax.training.sample_set``, per
pedestrian; ``kagt_jax.training.social_fit``, per window): the frozen model run over a split
in its training copies (``extracted_batches``), the copies' transform, the per-pedestrian
best-of-K and the features' standardisation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.data import eval_plan, make_batch
from kagt_jax.model.network import model_of
from kagt_jax.model.rng import stream
from kagt_jax.model.sample_set import (
    agent_frame,
    encoder_and_out,
    offset_scale,
    rotate,
    scene_geometry,
    set_features,
)


def transform_copy(key, pos, rel, speed: float = 1.0):
    """Each window of ``pos, rel [B, T, N, 2]`` rotated by a uniform angle and mirrored
    (y -> -y first) with probability 1/2; ``speed > 1``: also scaled by a log-uniform factor
    in ``[1 / speed, speed]`` (its own stream: the angles and flips stay as they were)."""
    B = pos.shape[0]
    ka, kf = jax.random.split(key)
    th = jax.random.uniform(ka, (B,), pos.dtype, 0.0, 2 * jnp.pi)
    f = jnp.where(jax.random.bernoulli(kf, 0.5, (B,)), -1.0, 1.0).astype(pos.dtype)
    c, s = jnp.cos(th), jnp.sin(th)
    if speed > 1.0:
        ls = jnp.log(jnp.asarray(speed, pos.dtype))
        g = jnp.exp(jax.random.uniform(jax.random.fold_in(key, 3), (B,), pos.dtype, -ls, ls))
        c, s = c * g, s * g
    m = jnp.stack([jnp.stack([c, s], -1), jnp.stack([-s * f, c * f], -1)], -2)  # x @ m
    g = lambda x: jnp.einsum("btnk,bkl->btnl", x, m)
    return g(pos), g(rel)


def _extract_fn(model, obs_len, speed_norm: bool, copy_speed: float, geometry: bool):
    @jax.jit
    def extract(variables, pos, rel, mask, key, transform):
        pos, rel = jax.lax.cond(transform, lambda: transform_copy(key, pos, rel, copy_speed),
                                lambda: (pos, rel))
        obs_rel, obs_pos = rel[:, :obs_len], pos[:, :obs_len]
        out, enc = encoder_and_out(model, variables, obs_rel, mask, obs_pos)
        cs = agent_frame(obs_rel)
        fut = (pos[:, obs_len:] - pos[:, obs_len - 1:obs_len]).transpose(0, 2, 1, 3)
        got = {"feats": set_features(obs_rel, obs_pos, mask, out, enc, speed_norm),
               "gt": rotate(fut, cs[:, :, None]),  # [B, N, T', 2] in the agent frame
               "v": rotate(obs_rel[:, -1], cs),  # [B, N, 2] the last step, same frame
               "s": offset_scale(obs_rel, speed_norm), "mask": mask}
        if geometry:
            got["geom"] = scene_geometry(obs_pos, obs_rel)
        return got

    return extract


def extracted_batches(model_cfg, variables, split, data_cfg, copies: int = 1, seed: int = 0,
                      speed_norm: bool = False, copy_speed: float = 1.0,
                      geometry: bool = False):
    """Yield ``(n_pad, arrays)`` per eval batch of ``split``'s windows, for each of
    ``copies`` versions (the first as recorded, the others transformed by ``transform_copy``
    with ``copy_speed``, from the ``set_copies`` stream of ``seed``): the frozen model's head
    inputs ``feats [W, n, F]``, the future ``gt [W, n, T', 2]`` (relative to the last
    observed position, in each pedestrian's frame), the last step ``v [W, n, 2]`` (same
    frame), the offset scale ``s [W, n]`` (``offset_scale``), ``mask [W, n]`` and with
    ``geometry`` ``geom [W, n, n, 6]`` (``scene_geometry``), as float32 numpy arrays of the
    batch's real windows."""
    fn = _extract_fn(model_of(model_cfg, data_cfg.pred_len), data_cfg.obs_len, speed_norm,
                     copy_speed, geometry)
    key = stream(seed, "set_copies")
    for c in range(copies):
        for bi, (idx, n_pad) in enumerate(eval_plan(split, data_cfg.eval_buckets, 1024,
                                                    cap=False)):
            b = make_batch(split, idx, n_pad)
            k = jax.random.fold_in(jax.random.fold_in(key, c), bi)
            got = jax.device_get(fn(variables, b.pos, b.rel, b.mask, k, c > 0))
            keep = idx >= 0
            yield n_pad, {name: np.asarray(x)[keep].astype(np.float32)
                          for name, x in got.items()}


def best_of_k(tracks, gt, k: int):
    """Per-pedestrian best-of-``k`` ADE and FDE of agent-frame ``tracks [P, K, T', 2]``."""
    d = jnp.sqrt(jnp.sum(jnp.square(tracks[:, :k] - gt[:, None]), -1))
    return jnp.min(jnp.mean(d, -1), -1), jnp.min(d[..., -1], -1)


def feature_norm(feats) -> tuple[np.ndarray, np.ndarray]:
    """``(mean [F], std [F])`` the head standardises its features with (training split)."""
    return feats.mean(0), feats.std(0) + 1e-3


__all__ = ["best_of_k", "extracted_batches", "feature_norm", "transform_copy"]
