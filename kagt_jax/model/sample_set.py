"""A learned sample set on a frozen trajectory model: K trajectories per pedestrian, trained
for best-of-K (the ``set`` entry of ``sampling.SAMPLERS``; docs/decisions.md,
"A forecaster worth using").

The per-step Gaussians of Social-STGCNN and KAGT are trained for likelihood, and their K
samples are then drawn blindly: nothing in training asks that *one of K* samples be close.
This head asks exactly that. For each pedestrian it reads the frozen model's view of the
scene (its graph encoder's output ``enc [B, 8, N, C]``, the TXP-CNN's Gaussians
``out [B, 12, N, 5]``), the observed track and the nearest neighbour, all in the
pedestrian's own frame (``agent_frame``: x along its last heading), and emits K future tracks
as offsets from constant velocity in that frame, rotated back to the world. Trained with a
winner-takes-all loss (the field's variety / multiple-choice loss: only the sample closest
to the truth is pulled to it; ``relax`` of the loss goes to all, so none is left unused)
plus, on sample 0 alone, the plain mean ADE, so that sample 0 is the K = 1 prediction.

Shapes: ``set_features(...) -> feats [B, N, F]``, ``SampleSetNet(feats) -> [B, N, K, T, 2]``
offsets; ``set_trajectories(...) -> [K, B, T, N, 2]`` absolute positions (the samplers'
layout); ``assign_indices`` re-pairs them across a window's pedestrians (``SetConfig.assign``).
Pure functions and one linen module; fitting is ``kagt_jax.training.sample_set``.
"""

from __future__ import annotations

from dataclasses import dataclass

import flax.linen as nn
import jax.numpy as jnp

from kagt_jax.model.network import forward, gaussian_params
from kagt_jax.model.pairing import ASSIGN_RADIUS_M, assign_indices
from kagt_jax.model.social_set import SocialBlock


@dataclass(frozen=True)
class SetConfig:
    """The sample-set head and its fit (``kagt_jax.training.sample_set``)."""

    k: int = 20  # samples per pedestrian (the protocol's best of 20)
    # The defaults are the Ray Tune search's choice on validation (docs/decisions.md, "The
    # set head's search"; results/set_search/chosen.json). The first settings, which the
    # search started from, are ``FIRST_SETTINGS``.
    hidden: int = 128
    depth: int = 3  # the head's hidden layers
    relax: float = 0.02620139196901983  # share of the loss spread over all K (relaxed WTA)
    mean_weight: float = 0.06988143713505768  # weight of sample 0's own ADE (the K = 1 guess)
    fde_weight: float = 0.39702608901851066  # the per-sample error is ADE + this * FDE
    epochs: int = 20
    lr: float = 0.0012950897207798357
    batch: int = 256  # pedestrians per update
    copies: int = 2  # training windows seen in 1 + (copies - 1) random rotations and flips
    seed: int = 0
    # Speed: each pedestrian's inputs in units of its own speed (``agent_speed``) and its
    # offsets scaled back, so a walker twice as fast looks to the head like any other (the
    # encoder's features stay as they are); ``copy_speed > 1``: the transformed training
    # copies are also sped up by a log-uniform factor in ``[1 / copy_speed, copy_speed]``.
    # Off by default: chosen by the screening on validation (sn_saug), but its five-seed
    # refit did not hold its claim against the served sets (docs/decisions.md, "Sets that
    # travel between speeds"); a set saved before they existed had neither (``BEFORE_SPEED``).
    speed_norm: bool = False
    copy_speed: float = 1.0
    # Inference only (no refit): pair the K samples of the pedestrians of a window so that
    # the joint scene samples collide less (``assign_indices``; docs/decisions.md, rule 5).
    assign: bool = False
    assign_near: int = 0  # > 0: the pairing looks at that many nearest others only (crowds)
    # Anchors and a trajectory basis (EigenTrajectory's ideas, our code; docs/decisions.md,
    # "Anchors and a trajectory basis for the set"): ``basis = r > 0``: each sample's offsets
    # are r coefficients on the first r principal directions of the training offsets
    # (``set_vars["basis"] [r, 2 T']``, ``set_vars["basis_mean"] [2 T']``), a smooth low-rank
    # track; ``anchors``: the output layer's bias starts at K k-means centres of the training
    # offsets (in the basis's coefficients when there is one), so each sample starts at its
    # own mode instead of all at constant velocity. Off by default (a set saved before them
    # had neither).
    basis: int = 0
    anchors: bool = False
    # The social set decoder (``kagt_jax.model.social_set``; docs/decisions.md, "A social set
    # decoder"): ``social = L > 0`` residual blocks of attention across the window's
    # pedestrians after the hidden layers (the fit then runs on whole windows,
    # ``kagt_jax.training.social_fit``), and ``joint_weight`` times the joint (scene-level)
    # relaxed best-of-K loss added to the per-pedestrian one. Off by default.
    social: int = 0
    joint_weight: float = 0.0


# The set head's first settings (chosen by hand; the search's starting point): the committed
# sets fitted before the search used them, and their sample_set.json records them.
FIRST_SETTINGS = dict(hidden=256, depth=2, relax=0.05, mean_weight=1.0, fde_weight=0.5,
                      epochs=30, lr=1e-3, batch=512, copies=2)
# What a set saved before the speed options (and the search's points) had.
BEFORE_SPEED = dict(speed_norm=False, copy_speed=1.0)
# What a set saved before anchors and the basis had.
BEFORE_BASIS = dict(basis=0, anchors=False, social=0, joint_weight=0.0)


def rotate(x, cs):
    """``x [..., 2]`` into the frame whose x axis is the unit vector ``cs [..., 2]``."""
    c, s = cs[..., 0:1], cs[..., 1:2]
    return jnp.concatenate([c * x[..., 0:1] + s * x[..., 1:2],
                            -s * x[..., 0:1] + c * x[..., 1:2]], axis=-1)


def unrotate(x, cs):
    """The inverse of ``rotate``."""
    c, s = cs[..., 0:1], cs[..., 1:2]
    return jnp.concatenate([c * x[..., 0:1] - s * x[..., 1:2],
                            s * x[..., 0:1] + c * x[..., 1:2]], axis=-1)


def agent_frame(obs_rel):
    """``obs_rel [B, T, N, 2]`` -> ``cs [B, N, 2]``: each pedestrian's heading over its last
    two observed steps as a unit vector ((1, 0) for one standing still)."""
    d = obs_rel[:, -1] + obs_rel[:, -2]
    n = jnp.sqrt(jnp.sum(d * d, axis=-1, keepdims=True))
    still = n < 1e-3
    return jnp.where(still, jnp.array([1.0, 0.0], d.dtype), d / jnp.where(still, 1.0, n))


# The least speed ``agent_speed`` gives (m a step): a pedestrian standing still is read at it.
SPEED_FLOOR_M = 0.1


def agent_speed(obs_rel):
    """``obs_rel [B, T, N, 2]`` -> ``[B, N]``: each pedestrian's mean step length over its
    last three observed steps, at least ``SPEED_FLOOR_M``."""
    step = jnp.sqrt(jnp.sum(jnp.square(obs_rel[:, -3:]), -1) + 1e-12)  # [B, 3, N]
    return jnp.maximum(jnp.mean(step, axis=1), SPEED_FLOOR_M)


def _nearest(obs_pos, obs_rel, mask, cs, scale=None):
    """The nearest other real pedestrian at the last observed frame, in each pedestrian's
    frame: ``[B, N, 5]`` (relative position, relative velocity, 1 / (1 + distance); lengths
    divided by ``scale [B, N]`` when given); zeros for a pedestrian alone."""
    p, v = obs_pos[:, -1], obs_rel[:, -1]  # [B, N, 2]
    dp = p[:, None, :, :] - p[:, :, None, :]  # [B, i, j, 2]: j relative to i
    d2 = jnp.sum(dp * dp, -1)
    N = p.shape[1]
    other = (mask[:, None, :] > 0) & ~jnp.eye(N, dtype=bool)[None]
    d2 = jnp.where(other, d2, jnp.inf)
    j = jnp.argmin(d2, axis=-1)  # [B, N]
    has = jnp.isfinite(jnp.min(d2, axis=-1))[..., None]
    take = lambda a: jnp.take_along_axis(a, j[..., None, None], axis=2)[:, :, 0]
    u = 1.0 if scale is None else 1.0 / scale[..., None]
    rp = rotate(take(dp), cs) * u
    rv = rotate(take(v[:, None, :, :] - v[:, :, None, :]), cs) * u
    inv = 1.0 / (1.0 + jnp.sqrt(jnp.maximum(jnp.min(d2, -1), 0.0))[..., None] * u)
    return jnp.where(has, jnp.concatenate([rp, rv, inv], -1), 0.0)


def scene_geometry(obs_pos, obs_rel):
    """``obs_pos, obs_rel [B, T, N, 2]`` -> ``geom [B, N, N, 6]``: pedestrian j at the last
    observed frame as pedestrian i sees it, for the social decoder: j's position and velocity
    relative to i's in i's frame (``agent_frame``), ``log(0.1 + distance)`` and a 1."""
    cs = agent_frame(obs_rel)[:, :, None, :]
    p, v = obs_pos[:, -1], obs_rel[:, -1]  # [B, N, 2]
    dp = p[:, None, :, :] - p[:, :, None, :]  # [B, i, j, 2]: j relative to i
    dv = v[:, None, :, :] - v[:, :, None, :]
    d = jnp.sqrt(jnp.sum(dp * dp, -1, keepdims=True) + 1e-12)
    return jnp.concatenate([rotate(dp, cs), rotate(dv, cs), jnp.log(0.1 + d),
                            jnp.ones_like(d)], -1)


def set_features(obs_rel, obs_pos, mask, out, enc, speed_norm: bool = False):
    """Per-pedestrian inputs of the head, ``[B, N, F]`` with ``F = 2 (T - 1) + 3 T' + T C + 5``
    (95 for 8 observed and 12 predicted steps and C = 5): the observed steps, the predicted
    means (both in the pedestrian's frame), each predicted Gaussian's log area
    (``log sqrt(det Sigma)``, the same in any frame), the encoder's features and the nearest
    neighbour (``_nearest``). ``speed_norm``: every length in units of ``agent_speed`` (the
    log areas less ``2 log speed``; the encoder's features as they are)."""
    cs = agent_frame(obs_rel)
    B, T, N, _ = obs_rel.shape
    sp = agent_speed(obs_rel) if speed_norm else None
    u = 1.0 if sp is None else 1.0 / sp[:, :, None, None]
    obs = rotate(obs_rel[:, 1:].transpose(0, 2, 1, 3), cs[:, :, None]) * u  # [B, N, T-1, 2]
    mu, sigma, rho = gaussian_params(out)
    mu_a = rotate(mu.transpose(0, 2, 1, 3), cs[:, :, None]) * u  # [B, N, T', 2]
    logarea = (jnp.sum(jnp.log(sigma), -1) + 0.5 * jnp.log(jnp.maximum(1 - rho * rho, 1e-6)))
    if sp is not None:
        logarea = logarea - 2.0 * jnp.log(sp)[:, None, :]
    parts = [obs.reshape(B, N, -1), mu_a.reshape(B, N, -1), logarea.transpose(0, 2, 1),
             enc.transpose(0, 2, 1, 3).reshape(B, N, -1),
             _nearest(obs_pos, obs_rel, mask, cs, sp)]
    return jnp.concatenate(parts, -1) * mask[..., None]


class SampleSetNet(nn.Module):
    """``feats [..., F]`` (standardised by ``mean``/``std``) -> K offsets ``[..., K, T', 2]``
    from constant velocity, in the pedestrian's frame. ``basis > 0``: the output layer gives
    ``basis`` coefficients a sample, mapped by ``basis_vecs = (vecs [r, 2 T'], mean [2 T'])``
    to its offsets. ``social > 0``: ``feats [B, N, F]`` are whole windows and ``scene =
    (geom [B, N, N, G], mask [B, N])`` (``scene_geometry``) feeds ``social`` blocks of
    attention across their pedestrians (``social_set.SocialBlock``)."""

    k: int = 20
    hidden: int = 256
    pred_len: int = 12
    depth: int = 2  # hidden layers ("in", "mid", then "mid2", "mid3", ...)
    basis: int = 0
    social: int = 0

    @nn.compact
    def __call__(self, feats, mean, std, basis_vecs=None, scene=None):
        h = (feats - mean) / std
        h = nn.gelu(nn.Dense(self.hidden, name="in")(h))
        for i in range(1, self.depth):
            h = nn.gelu(nn.Dense(self.hidden, name="mid" if i == 1 else f"mid{i}")(h))
        for i in range(self.social):
            h = SocialBlock(self.hidden, name=f"social{i}")(h, *scene)
        width = self.basis or self.pred_len * 2
        o = nn.Dense(self.k * width, name="out",
                     kernel_init=nn.initializers.variance_scaling(0.1, "fan_in", "normal"))(h)
        o = o.reshape(o.shape[:-1] + (self.k, width))
        if self.basis:
            vecs, bmean = basis_vecs
            o = o @ vecs + bmean
        return o.reshape(o.shape[:-2] + (self.k, self.pred_len, 2))


def head_net(cfg: SetConfig, pred_len: int) -> SampleSetNet:
    """The head of a set of config ``cfg``."""
    return SampleSetNet(cfg.k, cfg.hidden, pred_len, cfg.depth, cfg.basis, cfg.social)


def basis_of(set_vars: dict):
    """``(vecs, mean)`` of a set's trajectory basis, or None for a set without one."""
    return (set_vars["basis"], set_vars["basis_mean"]) if "basis" in set_vars else None


def head_offsets(set_vars: dict, feats, cfg: SetConfig, pred_len: int, params=None,
                 scene=None):
    """The head's offsets ``[..., K, T', 2]`` for ``feats [..., F]`` (``params``: other
    parameters than ``set_vars["params"]``, e.g. while fitting; ``scene``: the social
    decoder's ``(geom, mask)``)."""
    p = set_vars["params"] if params is None else params
    return head_net(cfg, pred_len).apply({"params": p}, feats, set_vars["mean"],
                                         set_vars["std"], basis_of(set_vars), scene)


def cv_plus(offsets, v):
    """Offsets ``[..., K, T', 2]`` plus constant velocity ``v [..., 2]`` (the last observed
    step, repeated): tracks relative to the last observed position."""
    t = jnp.arange(1, offsets.shape[-2] + 1, dtype=offsets.dtype)[:, None]
    return v[..., None, None, :] * t + offsets


def offset_scale(obs_rel, speed_norm: bool):
    """What the head's offsets are multiplied by: ``agent_speed [B, N]`` or 1."""
    B, _, N, _ = obs_rel.shape
    return agent_speed(obs_rel) if speed_norm else jnp.ones((B, N), obs_rel.dtype)


def agent_tracks(offsets, obs_rel, speed_norm: bool = False):
    """Offsets ``[B, N, K, T', 2]`` -> tracks relative to the last observed position, in the
    pedestrian's frame (``cv_plus`` with the last observed step in that frame; the offsets
    times ``offset_scale``)."""
    if speed_norm:
        offsets = offsets * offset_scale(obs_rel, True)[..., None, None, None]
    return cv_plus(offsets, rotate(obs_rel[:, -1], agent_frame(obs_rel)))


def set_trajectories(tracks, obs_rel, last_pos):
    """Agent-frame tracks ``[B, N, K, T', 2]`` -> absolute ``[K, B, T', N, 2]``."""
    cs = agent_frame(obs_rel)
    world = unrotate(tracks, cs[:, :, None, None])
    return last_pos[None, :, None] + world.transpose(2, 0, 3, 1, 4)


def set_loss(tracks, gt_agent, cfg: SetConfig):
    """Per-pedestrian loss ``[...]`` of agent-frame ``tracks [..., K, T', 2]`` against the
    truth ``gt_agent [..., T', 2]`` (same frame): relaxed winner-takes-all over the K errors
    (ADE + ``fde_weight`` FDE) plus ``mean_weight`` times sample 0's error."""
    d = jnp.sqrt(jnp.sum(jnp.square(tracks - gt_agent[..., None, :, :]), -1) + 1e-12)
    err = jnp.mean(d, -1) + cfg.fde_weight * d[..., -1]  # [..., K]
    wta = (1.0 - cfg.relax) * jnp.min(err, -1) + cfg.relax * jnp.mean(err, -1)
    return wta + cfg.mean_weight * err[..., 0]


def encoder_and_out(model, variables, obs_rel, mask, obs_pos):
    """The frozen model in eval mode: ``(out [B, T', N, 5], enc [B, T, N, C])``, ``enc`` the
    graph encoder's output (the block's last PReLU, the TXP-CNN's input)."""
    out, inter = forward(model.apply, variables, obs_pos, obs_rel, mask, obs_rel.shape[1],
                         capture_intermediates=lambda m, _: m.name == "prelu",
                         mutable=["intermediates"])
    enc = inter["intermediates"]["prelu"]["__call__"][0] * mask[:, None, :, None]
    return out, enc


def sample_set(model, variables, set_vars, obs_rel, mask, obs_pos, cfg: SetConfig):
    """The K set trajectories ``[K, B, T', N, 2]`` and the backbone's ``out``."""
    out, enc = encoder_and_out(model, variables, obs_rel, mask, obs_pos)
    feats = set_features(obs_rel, obs_pos, mask, out, enc, cfg.speed_norm)
    scene = (scene_geometry(obs_pos, obs_rel), mask) if cfg.social else None
    off = head_offsets(set_vars, feats, cfg, out.shape[1], scene=scene)
    tracks = agent_tracks(off, obs_rel, cfg.speed_norm)
    smp = set_trajectories(tracks, obs_rel, obs_pos[:, -1])
    return (assign_indices(smp, mask, near=cfg.assign_near) if cfg.assign else smp), out


__all__ = ["ASSIGN_RADIUS_M", "BEFORE_BASIS", "BEFORE_SPEED", "SPEED_FLOOR_M", "SetConfig",
           "SampleSetNet", "agent_frame", "agent_speed", "agent_tracks", "assign_indices",
           "basis_of", "cv_plus", "encoder_and_out", "head_net", "head_offsets",
           "offset_scale", "rotate", "sample_set", "scene_geometry", "set_features", "set_loss",
           "set_trajectories", "unrotate"]
