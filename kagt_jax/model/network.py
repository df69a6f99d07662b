"""The model family: Social-STGCNN (``base``) and KAGT (``s_graph``, ``t_graph``, ``st_graph``).

``TrajectoryModel(cfg)(obs_rel [B, 8, N, 2], mask [B, N], train) -> [B, 12, N, 5]``: per future
step and pedestrian, ``mu_x, mu_y, log sigma_x, log sigma_y, rho_raw`` of the bivariate
Gaussian of the next displacement (``rho = tanh(rho_raw)``). Padded pedestrians (mask 0) are
zero after every layer and take no part in any softmax, degree or BatchNorm statistic.

Block (the reference's ST-GCN block, with the graph stages of READING section 3):
lift (1x1 conv 2->C) -> spatial graph -> BN, PReLU, temporal conv k=3, BN -> temporal graph
-> + residual (1x1 conv, BN) -> PReLU -> reshape -> TXP-CNN (3x3 convs, time as channels).

The KAGT readings (``ModelConfig``; docs/decisions.md, "KAGT readings"): ``attn_act``
("inner": a PReLU inside each attention graph conv, before the block's BN and PReLU;
"block": none, the block's activation is the one sigma of the paper's equation),
``attn_distance`` (the spatial attention's logits get ``-w_h * distance``, from
``obs_pos [B, 8, N, 2]``), ``spatial_norm`` ("bn": the block's BN on the attention output;
"residual": the BN on ``lift + attention``; "layer": a LayerNorm over the features of each
node instead of that BN, no running statistics).
"""

from __future__ import annotations

import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp

from kagt_jax.config import ModelConfig
from kagt_jax.errors import UserError
from kagt_jax.model.attention import AttentionGraphConv, PReLU
from kagt_jax.model.graph import base_adjacency, graph_conv
from kagt_jax.model.rng import torch_bias_init, torch_kernel_init
from kagt_jax.variants import VARIANTS


def dense(features: int, fan_in: int, name: str):
    """A 1x1 convolution over the last axis, initialised as PyTorch would."""
    return nn.Dense(features, kernel_init=torch_kernel_init, bias_init=torch_bias_init(fan_in),
                    name=name)


class MaskedBatchNorm(nn.Module):
    """BatchNorm over ``x [B, T, N, C]`` (features last) that sees only real pedestrians.

    ``mode="window"``: statistics per window (the reference trains one sequence per forward
    pass), and the running averages advance once per real window, in batch order, exactly as
    ``B`` successive PyTorch updates would. ``mode="batch"``: one set of statistics over all
    real entries of the batch, one running-average update. Test time uses the running
    averages. The running variance is the unbiased one, as in PyTorch.

    ``ema_weights [B]`` (window mode only): instead of updating the running averages, store
    ``sum_i ema_weights[i] * stats_i`` in them, the contribution of these windows to an update
    that the caller completes. This lets a batch be processed in micro-batches (the caller adds
    the contributions and the decayed old value) and gives population averages
    (``ema_weights = 1 / K``).

    ``seg [B, N]`` (window mode, training, with ``ema_weights [K]``): packed rows, the slot's
    window ``0 .. K-1`` (``-1``: empty). The statistics are then those of each window's slots
    (one-hot sums, ``[K, C]``), whichever rows they sit in: the same numbers as the window
    alone in its own row.
    """

    momentum: float = 0.1
    eps: float = 1e-5
    mode: str = "window"
    scale_init: str = "ones"  # "ones" (PyTorch >= 1.2) or "uniform" (U(0, 1), PyTorch <= 1.1)

    @nn.compact
    def __call__(self, x, mask, train: bool, ema_weights=None, seg=None):
        C = x.shape[-1]
        init = nn.initializers.ones if self.scale_init == "ones" else nn.initializers.uniform(1.0)
        scale = self.param("scale", init, (C,))
        bias = self.param("bias", nn.initializers.zeros, (C,))
        ra_mean = self.variable("batch_stats", "mean", lambda: jnp.zeros((C,), jnp.float32))
        ra_var = self.variable("batch_stats", "var", lambda: jnp.ones((C,), jnp.float32))
        m = jnp.broadcast_to(mask[:, None, :, None], x.shape[:-1] + (1,))
        if not train:
            y = (x - ra_mean.value) / jnp.sqrt(ra_var.value + self.eps)
            return (y * scale + bias) * m
        if seg is not None:
            return self._packed(x, m, mask, seg, ema_weights, scale, bias, ra_mean, ra_var)
        axes = (1, 2) if self.mode == "window" else (0, 1, 2)
        cnt = jnp.sum(m, axis=axes, keepdims=True)
        safe = jnp.maximum(cnt, 1.0)
        mean = jnp.sum(x * m, axis=axes, keepdims=True) / safe
        var = jnp.sum(jnp.square(x - mean) * m, axis=axes, keepdims=True) / safe
        y = (x - mean) / jnp.sqrt(var + self.eps)
        out = (y * scale + bias) * m
        if not self.is_initializing():
            mom = self.momentum
            unbiased = var * cnt / jnp.maximum(cnt - 1.0, 1.0)
            if self.mode == "window" and ema_weights is not None:
                ra_mean.value = ema_weights @ mean.reshape(-1, C)
                ra_var.value = ema_weights @ unbiased.reshape(-1, C)
            elif self.mode == "window":
                mean_w = mean.reshape(-1, C)
                var_w = unbiased.reshape(-1, C)
                valid = (cnt.reshape(-1) > 0).astype(x.dtype)  # filler windows do not count
                later = jnp.cumsum(valid[::-1])[::-1] - valid  # real windows after this one
                w = valid * mom * (1.0 - mom) ** later
                keep = (1.0 - mom) ** jnp.sum(valid)
                ra_mean.value = keep * ra_mean.value + w @ mean_w
                ra_var.value = keep * ra_var.value + w @ var_w
            else:
                ra_mean.value = (1 - mom) * ra_mean.value + mom * mean.reshape(C)
                ra_var.value = (1 - mom) * ra_var.value + mom * unbiased.reshape(C)
        return out

    def _packed(self, x, m, mask, seg, ema_weights, scale, bias, ra_mean, ra_var):
        """Window statistics of packed rows: ``onehot [B, N, K]`` sums over frames and slots."""
        if self.mode != "window" or ema_weights is None:
            raise ValueError("packed rows (seg) need mode='window' and ema_weights [K]")
        K, T = ema_weights.shape[0], x.shape[1]
        oh = jax.nn.one_hot(seg, K, dtype=x.dtype) * mask[..., None]  # [B, N, K]
        cnt = T * jnp.sum(oh, axis=(0, 1))[:, None]  # [K, 1]
        safe = jnp.maximum(cnt, 1.0)
        mean = jnp.einsum("btnc,bnk->kc", x, oh) / safe
        d = x - jnp.einsum("bnk,kc->bnc", oh, mean)[:, None]
        var = jnp.einsum("btnc,bnk->kc", jnp.square(d), oh) / safe
        y = d / jnp.sqrt(jnp.einsum("bnk,kc->bnc", oh, var)[:, None] + self.eps)
        if not self.is_initializing():
            ra_mean.value = ema_weights @ mean
            ra_var.value = ema_weights @ (var * cnt / jnp.maximum(cnt - 1.0, 1.0))
        return (y * scale + bias) * m


class TimeConv(nn.Module):
    """The block's temporal convolution, ``x [B, T, N, C] -> [B, T, N, features]``: kernel 3
    over the frames, zero padded, with the parameters of ``nn.Conv(features, (3, 1),
    padding=((1, 1), (0, 0)))`` (``kernel [3, 1, C, features]``, ``bias``; PyTorch's
    initialisation). Computed as one matmul of each node's three frames ``[x[t-1], x[t],
    x[t+1]]`` with the kernel laid out ``[3 * C, features]``: XLA's CPU convolution of so few
    channels was slow, forward and backward (docs/decisions.md, "The temporal convolution as
    one matmul", has the measurement)."""

    features: int

    @nn.compact
    def __call__(self, x):
        C = x.shape[-1]
        k = self.param("kernel", torch_kernel_init, (3, 1, C, self.features))
        b = self.param("bias", torch_bias_init(3 * C), (self.features,))
        xp = jnp.pad(x, ((0, 0), (1, 1), (0, 0), (0, 0)))  # zero frames at both ends
        taps = jnp.concatenate([xp[:, :-2], xp[:, 1:-1], xp[:, 2:]], axis=-1)
        return taps @ k.reshape(3 * C, self.features) + b


def _to_txp(x, reshape):
    """``[B, T, N, C]`` -> TXP-CNN input ``[B, C', N, T']`` (NHWC with time as channels)."""
    B, T, N, C = x.shape
    if reshape == "reference":  # torch: (C, T, N).view(T, C, N), a raw C-order reshape
        r = x.transpose(0, 3, 1, 2).reshape(B, T, C, N)  # [B, T', C', N] in NCHW
        return r.transpose(0, 2, 3, 1)
    return x.transpose(0, 3, 2, 1)  # true transpose: (t, c, n) = x[c, t, n]


def _from_txp(y, reshape):
    """TXP-CNN output ``[B, C', N, K]`` (K future steps as channels) -> ``[B, K, N, C']``."""
    B, C, N, K = y.shape
    if reshape == "reference":  # torch: (K, C, N).view(C, K, N), then permute to (K, N, C)
        r = y.transpose(0, 3, 1, 2).reshape(B, C, K, N)
        return r.transpose(0, 2, 3, 1)
    return y.transpose(0, 3, 2, 1)


class PedConv(nn.Module):
    """A 3x3 convolution over the (feature, pedestrian) plane of ``x [B, C', N, Cin]``, zero
    padded, with the parameters of ``nn.Conv(features, (3, 3), padding=1)`` (``kernel [3, 3,
    Cin, Cout]``, ``bias``; PyTorch's initialisation).

    ``seg [B, N]`` (packed rows): a slot's left and right neighbours enter only when they are
    of its window, as the zero padding of a window alone would give. The three pedestrian
    taps are then stacked as channels, one ``(3, 1)`` convolution with the same kernel.

    ``form``: ``"conv"`` (XLA's convolution) or ``"matmul"`` (the nine taps stacked as
    channels, one matmul with the kernel laid out ``[9 * Cin, Cout]``): the same function up
    to float32 rounding. Under ``jax.vmap`` over models (a sweep's members) the convolution
    becomes a grouped one, which XLA's CPU backend runs as a loop of small convolutions,
    while the matmul becomes a batched matmul (docs/decisions.md, "The vmapped sweep on the
    CPU").
    """

    features: int
    fan_in: int
    form: str = "conv"

    @nn.compact
    def __call__(self, x, seg=None):
        cin = x.shape[-1]
        k = self.param("kernel", torch_kernel_init, (3, 3, cin, self.features))
        b = self.param("bias", torch_bias_init(self.fan_in), (self.features,))
        dn = ("NHWC", "HWIO", "NHWC")
        if seg is None and self.form == "conv":
            y = jax.lax.conv_general_dilated(x, k, (1, 1), ((1, 1), (1, 1)),
                                             dimension_numbers=dn)
            return y + b
        zero = jnp.zeros_like(x[:, :, :1])
        if seg is None:
            left, right = x[:, :, :-1], x[:, :, 1:]
        else:
            same = (seg[:, 1:] == seg[:, :-1]).astype(x.dtype)[:, None, :, None]  # [B,1,N-1,1]
            left, right = x[:, :, :-1] * same, x[:, :, 1:] * same
        left = jnp.concatenate([zero, left], axis=2)  # x[n - 1]
        right = jnp.concatenate([right, zero], axis=2)  # x[n + 1]
        xs = jnp.concatenate([left, x, right], axis=-1)  # channels (tap, cin)
        if self.form == "matmul":  # the feature taps too: channels (feature tap, tap, cin)
            xp = jnp.pad(xs, ((0, 0), (1, 1), (0, 0), (0, 0)))
            taps = jnp.concatenate([xp[:, :-2], xp[:, 1:-1], xp[:, 2:]], axis=-1)
            return taps @ k.reshape(9 * cin, self.features) + b
        y = jax.lax.conv_general_dilated(xs, k.reshape(3, 1, 3 * cin, self.features), (1, 1),
                                         ((1, 1), (0, 0)), dimension_numbers=dn)
        return y + b


class TXPCNN(nn.Module):
    """Time-extrapolator CNN: 3x3 convs over the (feature, pedestrian) plane, time as channels.

    ``x [B, C, N, 8] -> [B, C, N, 12]``. As in the reference, ``n_txpcnn`` convs are declared
    and the loop applies ``conv_0`` then ``conv_1 .. conv_{n-2}`` with residuals, then
    ``conv_out``; ``conv_{n-1}`` is stored but never applied (``store_unused``).
    """

    pred_len: int = 12
    n_txpcnn: int = 5
    store_unused: bool = False
    conv: str = "conv"  # PedConv's form

    @nn.compact
    def __call__(self, x, mask, seg=None):
        m = mask[:, None, :, None]

        def c3(name, cin):
            conv3 = PedConv(self.pred_len, cin * 9, self.conv, name=name)
            return lambda v: conv3(v, seg)

        x = PReLU(name="prelu_0")(c3("conv_0", x.shape[-1])(x * m)) * m
        for k in range(1, self.n_txpcnn - 1):
            x = (PReLU(name=f"prelu_{k}")(c3(f"conv_{k}", self.pred_len)(x)) + x) * m
        if self.store_unused:
            k = self.n_txpcnn - 1
            self.param(f"unused_conv_{k}_kernel", nn.initializers.zeros,
                       (3, 3, self.pred_len, self.pred_len))
            self.param(f"unused_conv_{k}_bias", nn.initializers.zeros, (self.pred_len,))
            self.param(f"unused_prelu_{k}", lambda _k: jnp.full((1,), 0.25, jnp.float32))
        return c3("conv_out", self.pred_len)(x) * m


class TrajectoryModel(nn.Module):
    """One module family for all four variants (see the module docstring). ``conv``: how
    the TXP-CNN's convolutions are computed (``PedConv.form``; the same parameters and,
    up to float32 rounding, the same function)."""

    cfg: ModelConfig = ModelConfig()
    pred_len: int = 12
    conv: str = "conv"

    @nn.compact
    def __call__(self, obs_rel, mask, train: bool = False, return_graphs: bool = False,
                 bn_weights=None, obs_pos=None, seg=None):
        """``obs_pos [B, T, N, 2]``: observed positions, needed by ``cfg.attn_distance``
        (only their differences enter the model, so any common origin gives the same).
        ``seg [B, N]`` (int): packed rows, each slot's window (``-1`` empty), numbered
        ``0 .. K-1`` with ``bn_weights [K]`` in training; every graph, BatchNorm statistic
        and TXP-CNN neighbour then stays inside its window (``None``: a window per row)."""
        c = self.cfg
        chex.assert_rank(obs_rel, 4)
        B, T, N, _ = obs_rel.shape
        chex.assert_shape(obs_rel, (B, T, N, 2))
        chex.assert_shape(mask, (B, N))
        if obs_pos is not None:
            chex.assert_shape(obs_pos, (B, T, N, 2))
        inner = c.attn_act == "inner"
        m4 = mask[:, None, :, None]

        def bn(name):
            norm = MaskedBatchNorm(c.bn_momentum, c.bn_eps, c.bn_stats, c.bn_scale_init, name=name)
            return lambda v, mask, train, w: norm(v, mask, train, w, seg if train else None)

        graphs = {}
        x_in = obs_rel * m4
        res = bn("res_bn")(dense(c.feat, 2, "res_conv")(x_in), mask, train, bn_weights)
        x = dense(c.feat, 2, "lift")(x_in) * m4

        # Spatial graph over the pedestrians of each frame.
        variant = VARIANTS[c.variant]
        if variant.spatial == "kernel":
            a = base_adjacency(x_in, mask, seg)  # [B, T, N, N] normalised Laplacian
            x = graph_conv(a, x)
            graphs["spatial"] = a
        elif variant.spatial == "attention":
            xs = x.reshape(B * T, N, c.feat)
            ms = jnp.broadcast_to(mask[:, None, :], (B, T, N)).reshape(B * T, N)
            ps = ss = None
            if seg is not None:
                ss = jnp.broadcast_to(seg[:, None, :], (B, T, N)).reshape(B * T, N)
            if c.attn_distance:
                if obs_pos is None:
                    raise UserError("model.attn_distance needs the observed positions: "
                                     "call the model with obs_pos [B, T, N, 2]")
                ps = obs_pos.reshape(B * T, N, 2)
            xs, a = AttentionGraphConv(c.heads, c.d_k, inner, c.attn_distance,
                                       name="spatial_attn")(xs, ms, return_graphs, ps, ss)
            xs = xs.reshape(B, T, N, c.feat)
            x = x + xs if c.spatial_norm == "residual" else xs
            if return_graphs:
                graphs["spatial"] = a.reshape(B, T, c.heads, N, N)

        if c.spatial_norm == "layer" and variant.spatial == "attention":
            x = nn.LayerNorm(epsilon=c.bn_eps, name="spatial_ln")(x) * m4
        else:
            x = bn("tcn_bn1")(x, mask, train, bn_weights)
        x = PReLU(name="tcn_prelu")(x)
        x = TimeConv(c.feat, name="tcn_conv")(x) * m4
        x = bn("tcn_bn2")(x, mask, train, bn_weights)

        # Temporal graph over the frames of each pedestrian.
        if variant.temporal:
            xt = x.transpose(0, 2, 1, 3).reshape(B * N, T, c.feat)
            mt = jnp.broadcast_to(mask[:, :, None], (B, N, T)).reshape(B * N, T)
            xt, a = AttentionGraphConv(c.heads, c.d_k, inner, name="temporal_attn")(
                xt, mt, return_graphs)
            x = xt.reshape(B, N, T, c.feat).transpose(0, 2, 1, 3)
            if return_graphs:
                graphs["temporal"] = a.reshape(B, N, c.heads, T, T)

        x = PReLU(name="prelu")(x + res) * m4
        v = _to_txp(x, c.reshape)
        v = TXPCNN(self.pred_len, c.n_txpcnn, store_unused=variant.spatial == "kernel",
                   conv=self.conv, name="txpcnn")(v, mask, seg)
        out = _from_txp(v, c.reshape) * m4
        return (out, graphs) if return_graphs else out


def gaussian_params(out):
    """``[..., 5]`` raw outputs -> ``(mu [..., 2], sigma [..., 2], rho [...])``."""
    return out[..., 0:2], jnp.exp(out[..., 2:4]), jnp.tanh(out[..., 4])


def model_of(cfg, pred_len: int | None = None, conv: str = "conv") -> TrajectoryModel:
    """The one way the package builds its model: from a ``Config`` (its ``model`` and
    ``data.pred_len``) or from a ``ModelConfig`` and ``pred_len`` (default 12); ``conv``:
    ``TrajectoryModel.conv`` ("conv", or "matmul" for models vmapped on the CPU)."""
    if conv not in ("conv", "matmul"):
        raise ValueError(f"conv must be 'conv' or 'matmul', not {conv!r}")
    if isinstance(cfg, ModelConfig):
        return TrajectoryModel(cfg, 12 if pred_len is None else pred_len, conv)
    return TrajectoryModel(cfg.model, cfg.data.pred_len if pred_len is None else pred_len,
                           conv)


def forward(apply_fn, variables, pos, rel, mask, obs_len: int, *,
            train: bool = False, **apply_kw):
    """The forward pass of training, evaluation and prediction alike: the model's ``apply``
    (``apply_fn``: a train state's ``state.apply_fn``, or ``model_of(cfg).apply``) on the
    first ``obs_len`` frames of a batch of windows.

    ``pos, rel [B, T, N, 2]`` (``T >= obs_len``): positions (relative to each window's origin)
    and displacements; ``mask [B, N]`` -> ``out [B, pred_len, N, 5]``, or ``(out, updated
    collections)`` when ``apply_kw`` names ``mutable`` (``Module.apply``'s keywords pass
    through: ``mutable``, ``bn_weights``, ``capture_intermediates``)."""
    return apply_fn(variables, rel[:, :obs_len], mask, train=train, obs_pos=pos[:, :obs_len],
                    **apply_kw)


@functools.lru_cache(maxsize=64)
def _init_program(model: TrajectoryModel, n: int, obs_len: int):
    """``model.init`` on a dummy input as one jitted program (per model and shape, kept).

    Run eagerly, flax's init compiles each of its primitives on its own, every new process
    again unless the compile cache holds them; one program compiles once and gives the same
    variables bit for bit (``tests/lib/test_readings.py``), in a fraction of the eager time
    (docs/decisions.md, "Start-up", has the measurement)."""

    def init(key):
        x = jnp.zeros((1, obs_len, n, 2), jnp.float32)
        return model.init(key, x, jnp.ones((1, n), jnp.float32), train=False, obs_pos=x)

    return jax.jit(init)


def init_variables(model: TrajectoryModel, key, n: int = 4, obs_len: int = 8):
    """Initialise ``{'params', 'batch_stats'}`` with a dummy ``[1, obs_len, n, 2]`` input."""
    return dict(_init_program(model, n, obs_len)(key))
