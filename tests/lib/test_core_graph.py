"""Core math, graphs and attention: each function of ``model/graph.py`` and
``model/attention.py`` against a float64 numpy transcription of its definition (the paper's
equations, READING section 3), on tiny inputs with padding.

These are the ``core`` tests (pyproject's marker): fast, eager, no golden numbers; the
mutation run (``scripts/mutation.py``) runs them alone."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.model import attention as at
from kagt_jax.model import graph as gr

pytestmark = pytest.mark.core


def _np_pair_mask(mask, seg=None):
    pm = mask[..., :, None] * mask[..., None, :]
    if seg is not None:
        pm = pm * (seg[..., :, None] == seg[..., None, :])
    return pm


def _close(a, b, tol=2e-5):
    np.testing.assert_allclose(np.asarray(a, np.float64), b, rtol=tol, atol=tol)


def test_pair_mask_and_sqdist_by_hand():
    mask = np.array([[1.0, 1.0, 0.0, 1.0]])
    seg = np.array([[0, 1, 1, 0]])
    assert np.array_equal(gr.pair_mask(jnp.asarray(mask)), _np_pair_mask(mask))
    expect = np.array([[[1, 0, 0, 1], [0, 1, 0, 0], [0, 0, 0, 0], [1, 0, 0, 1]]], float)
    assert np.array_equal(gr.pair_mask(jnp.asarray(mask), jnp.asarray(seg)), expect)
    p = np.array([[0.0, 0.0], [3.0, 4.0], [-1.0, 2.0]])
    d2 = np.sum((p[:, None] - p[None]) ** 2, -1)
    assert np.array_equal(gr.pair_sqdist(jnp.asarray(p)), d2)
    assert float(gr.pair_sqdist(jnp.asarray(p))[0, 1]) == 25.0


def _np_base_kernel(rel, mask):
    n = rel.shape[-2]
    k = np.zeros(rel.shape[:-2] + (n, n))
    for idx in np.ndindex(rel.shape[:-2]):
        for i in range(n):
            for j in range(n):
                if i == j:
                    k[idx + (i, j)] = 1.0
                else:
                    d = np.linalg.norm(rel[idx + (i,)] - rel[idx + (j,)])
                    k[idx + (i, j)] = 0.0 if d == 0 else 1.0 / d
    return k * _np_pair_mask(mask)


def _np_sym_normalize(a, mask):
    a = a * _np_pair_mask(mask)
    deg = a.sum(-1)
    inv = np.where(deg > 0, 1.0 / np.sqrt(np.where(deg > 0, deg, 1.0)), 0.0)
    return inv[..., :, None] * a * inv[..., None, :]


def test_base_kernel_and_laplacian_against_numpy():
    rng = np.random.default_rng(0)
    rel = rng.normal(size=(2, 3, 5, 2))
    rel[:, 0] = 0.0  # frame 0: all displacements zero, the zero Laplacian
    rel[1, 2, 3] = rel[1, 2, 1]  # two equal displacements: kernel 0 off the diagonal
    mask = np.array([[1, 1, 1, 0, 0], [1, 1, 1, 1, 0]], float)
    m = np.broadcast_to(mask[:, None], rel.shape[:-1])
    k = _np_base_kernel(rel, m)
    _close(gr.base_kernel(jnp.asarray(rel, jnp.float32), jnp.asarray(m, jnp.float32)), k)
    lap = np.eye(5) * _np_pair_mask(m) - _np_sym_normalize(k, m)
    got = gr.base_adjacency(jnp.asarray(rel, jnp.float32), jnp.asarray(mask, jnp.float32))
    _close(got, lap)
    # frame 0: every pair's kernel is 0, the self loop 1, so D^-1/2 A D^-1/2 = I, L = 0
    assert np.abs(np.asarray(got)[:, 0]).max() == 0.0
    assert np.abs(np.asarray(got)[0, 1, 3:]).max() == 0.0  # padded rows stay zero


def test_base_adjacency_with_segments_is_block_diagonal():
    rng = np.random.default_rng(1)
    rel = rng.normal(size=(1, 2, 4, 2)).astype(np.float32)
    mask = np.ones((1, 4), np.float32)
    seg = np.array([[0, 0, 1, 1]])
    got = np.asarray(gr.base_adjacency(jnp.asarray(rel), jnp.asarray(mask), jnp.asarray(seg)))
    for w in (slice(0, 2), slice(2, 4)):  # each window alone
        alone = gr.base_adjacency(jnp.asarray(rel[:, :, w]), jnp.asarray(mask[:, w]))
        _close(got[:, :, w, w], np.asarray(alone, np.float64))
    assert np.abs(got[:, :, 0:2, 2:4]).max() == 0.0


def test_normalized_adjacency_and_graph_conv_against_numpy():
    rng = np.random.default_rng(2)
    a = rng.uniform(size=(2, 4, 4))
    mask = np.array([[1, 1, 1, 0], [1, 1, 0, 0]], float)
    expect = _np_sym_normalize(a + np.eye(4), mask)
    got = gr.normalized_adjacency(jnp.asarray(a, jnp.float32), jnp.asarray(mask, jnp.float32))
    _close(got, expect)
    x = rng.normal(size=(2, 4, 3))
    adj = rng.normal(size=(2, 4, 4))  # not symmetric: out[w] = sum_v adj[v, w] x[v]
    expect = np.einsum("bvw,bvc->bwc", adj, x)
    _close(gr.graph_conv(jnp.asarray(adj, jnp.float32), jnp.asarray(x, jnp.float32)), expect)
    assert not np.allclose(expect, adj @ x)


# ----------------------------------------------------------------------------- attention


def _np_scores(q, k, mask, bias=None, seg=None):
    """Masked softmax over the real keys (of the query's window), padded rows zero."""
    G, M, H, d = q.shape
    logits = np.einsum("gmhd,gnhd->ghmn", q, k) / np.sqrt(d)
    if bias is not None:
        logits = logits + bias
    pm = _np_pair_mask(mask, seg)[:, None]
    s = np.zeros_like(logits)
    for g, h, m in np.ndindex(G, H, M):
        keys = pm[g, 0, m] > 0
        if keys.any():
            e = np.exp(logits[g, h, m, keys] - logits[g, h, m, keys].max())
            s[g, h, m, keys] = e / e.sum()
    return s


def _np_adjacency(q, k, mask, bias=None, seg=None):
    """The paper's graph: ``A = D^-1/2 ((S + S^T) / 2 + I) D^-1/2`` on the real nodes."""
    s = _np_scores(q, k, mask, bias, seg)
    s = 0.5 * (s + np.swapaxes(s, -1, -2))
    return _np_sym_normalize(s + np.eye(q.shape[1]), mask[:, None, :])


def _qkv(seed, G=3, M=5, H=2, d=4, C=3):
    rng = np.random.default_rng(seed)
    q, k = rng.normal(size=(G, M, H, d)), rng.normal(size=(G, M, H, d))
    v = rng.normal(size=(G, M, H, C))
    mask = np.ones((G, M))
    mask[0, 3:] = 0.0
    mask[2, 1:] = 0.0  # a group with one real node
    return q, k, v, mask


def _j(*xs):
    return [jnp.asarray(x, jnp.float32) for x in xs]


def test_attention_scores_and_adjacency_against_numpy():
    q, k, v, mask = _qkv(3)
    s = at.attention_scores(*_j(q, k, mask))
    _close(s, _np_scores(q, k, mask))
    real = mask[:, None, :] > 0
    _close(np.where(real, np.asarray(s).sum(-1), 1.0), np.ones(s.shape[:-1]))  # rows sum to 1
    _close(at.attention_adjacency(*_j(q, k, mask)), _np_adjacency(q, k, mask))


def test_attention_with_a_distance_bias_and_segments_against_numpy():
    q, k, v, mask = _qkv(4)
    rng = np.random.default_rng(5)
    pos = rng.normal(size=(3, 5, 2)) * 2.0
    w = np.array([0.5, 2.0])
    dist = np.sqrt(np.sum((pos[:, :, None] - pos[:, None]) ** 2, -1))
    bias = -w[None, :, None, None] * (dist * _np_pair_mask(mask))[:, None]
    got_bias = at.distance_bias(*_j(pos, mask, w))
    _close(got_bias, bias)
    assert np.all(np.asarray(got_bias)[0, :, 3:, :] == 0)  # padded nodes get 0
    seg = np.array([[0, 0, 1, 1, 1]] * 3)
    expect = _np_adjacency(q, k, mask, bias, seg)
    _close(at.attention_adjacency(*_j(q, k, mask, bias), seg=jnp.asarray(seg)), expect)
    expect_out = np.einsum("ghmn,gnhc->gmhc", expect, v)
    got = at.attention_aggregate(*_j(q, k, v, mask, bias), seg=jnp.asarray(seg))
    _close(got, expect_out)


def _against_central_differences(f_np, args, grads, points, h=1e-6):
    """Each gradient ``grads[i]`` at the entries ``points[i]`` against central differences
    of the float64 function ``f_np(*args)``."""
    for which, (x, gx, idxs) in enumerate(zip(args, grads, points, strict=True)):
        for idx in idxs:
            e = np.zeros_like(x)
            e[idx] = h
            moved = list(args)
            moved[which] = x + e
            up = f_np(*moved)
            moved[which] = x - e
            fd = (up - f_np(*moved)) / (2 * h)
            np.testing.assert_allclose(float(gx[idx]), fd, rtol=2e-3, atol=2e-4)


@pytest.mark.parametrize("M", [5, at.SMALL_GROUP + 2])  # the small route and the batched one
def test_attention_aggregate_and_its_gradients_against_numpy(M):
    q, k, v, mask = _qkv(6, M=M)
    adj = _np_adjacency(q, k, mask)
    expect = np.einsum("ghmn,gnhc->gmhc", adj, v)  # head_h = A_h V_h
    _close(at.attention_aggregate(*_j(q, k, v, mask)), expect)
    # the hand-written backward passes against central differences of the numpy formula
    rng = np.random.default_rng(7)
    g = rng.normal(size=expect.shape)
    f = lambda q_, k_, v_: jnp.sum(at.attention_aggregate(q_, k_, v_, jnp.asarray(
        mask, jnp.float32)) * jnp.asarray(g, jnp.float32))
    grads = jax.grad(f, argnums=(0, 1, 2))(*_j(q, k, v))
    f_np = lambda q_, k_, v_: float(np.sum(np.einsum(
        "ghmn,gnhc->gmhc", _np_adjacency(q_, k_, mask), v_) * g))
    idxs = [(0, 1, 0, 2), (1, 0, 1, 1), (0, 4, 1, 0), (1, M - 1, 0, 0)]
    _against_central_differences(f_np, (q, k, v), grads, [idxs] * 3)


def test_gradients_through_a_distance_bias_against_numpy():
    """The batched route's backward pass with a logit bias (the spatial graph's distance
    term): the gradients with respect to q, the positions and the distance weights against
    central differences of the numpy formula; two pedestrians at one spot (distance 0, whose
    gradient is defined as 0) keep every gradient finite."""
    M = at.SMALL_GROUP + 2
    q, k, v, mask = _qkv(9, M=M)
    rng = np.random.default_rng(10)
    pos = rng.normal(size=(3, M, 2)) * 2.0
    pos[1, 2] = pos[1, 1]  # two at one spot
    w = np.array([0.5, 2.0])
    g = rng.normal(size=v.shape)
    mj = jnp.asarray(mask, jnp.float32)

    def f(q_, pos_, w_):
        bias = at.distance_bias(pos_, mj, w_)
        out = at.attention_aggregate(q_, jnp.asarray(k, jnp.float32),
                                     jnp.asarray(v, jnp.float32), mj, bias)
        return jnp.sum(out * jnp.asarray(g, jnp.float32))

    def f_np(q_, pos_, w_):
        dist = np.sqrt(np.sum((pos_[:, :, None] - pos_[:, None]) ** 2, -1))
        bias = -w_[None, :, None, None] * (dist * _np_pair_mask(mask))[:, None]
        return float(np.sum(np.einsum("ghmn,gnhc->gmhc",
                                      _np_adjacency(q_, k, mask, bias), v) * g))

    grads = jax.grad(f, argnums=(0, 1, 2))(*_j(q, pos, w))
    assert all(np.isfinite(np.asarray(gx)).all() for gx in grads)
    points = ([(0, 1, 0, 2), (1, M - 1, 1, 1)], [(0, 0, 1), (1, 4, 0), (1, M - 1, 1)],
              [(0,), (1,)])
    _against_central_differences(f_np, (q, pos, w), grads, points)


def test_attention_layer_against_numpy_with_its_own_weights():
    """``AttentionGraphConv``: ``out = PReLU(concat_h(A_h X W_h^V) W^O)`` masked, with
    ``Q = X W^Q`` and ``K = X W^K`` split into heads, and the distance-aware logits."""
    G, M, C, H, d = 2, 4, 3, 2, 4
    rng = np.random.default_rng(8)
    x = rng.normal(size=(G, M, C))
    mask = np.array([[1, 1, 1, 0], [1, 1, 1, 1]], float)
    pos = rng.normal(size=(G, M, 2))
    layer = at.AttentionGraphConv(heads=H, d_k=d, distance=True)
    params = layer.init(jax.random.key(0), *_j(x, mask), pos=jnp.asarray(pos, jnp.float32))
    p = jax.tree.map(lambda a: np.asarray(a, np.float64), params["params"])
    assert p["prelu"]["alpha"][0] == 0.25
    q = (x @ p["query"]["kernel"]).reshape(G, M, H, d)
    k = (x @ p["key"]["kernel"]).reshape(G, M, H, d)
    v = (x @ p["value"]["kernel"]).reshape(G, M, H, C)
    w = np.log1p(np.exp(p["dist_w"]))  # softplus
    assert np.allclose(w, 1.0)  # one logit per metre at init (DIST_INIT)
    dist = np.sqrt(np.sum((pos[:, :, None] - pos[:, None]) ** 2, -1)) * _np_pair_mask(mask)
    adj = _np_adjacency(q, k, mask, -w[None, :, None, None] * dist[:, None])
    heads = np.einsum("ghmn,gnhc->gmhc", adj, v).reshape(G, M, H * C)
    o = heads @ p["out"]["kernel"]
    o = np.where(o >= 0, o, 0.25 * o) * mask[..., None]
    out, graph = layer.apply(params, *_j(x, mask), return_graph=True,
                             pos=jnp.asarray(pos, jnp.float32))
    _close(out, o)
    _close(graph, adj)
    linear = at.AttentionGraphConv(heads=H, d_k=d, activation=False)
    lp = linear.init(jax.random.key(1), *_j(x, mask))
    assert "prelu" not in lp["params"]
    got, none = linear.apply(lp, *_j(x, mask))
    assert none is None
    lp64 = jax.tree.map(lambda a: np.asarray(a, np.float64), lp["params"])
    q = (x @ lp64["query"]["kernel"]).reshape(G, M, H, d)
    k = (x @ lp64["key"]["kernel"]).reshape(G, M, H, d)
    v = (x @ lp64["value"]["kernel"]).reshape(G, M, H, C)
    heads = np.einsum("ghmn,gnhc->gmhc", _np_adjacency(q, k, mask), v).reshape(G, M, H * C)
    _close(got, heads @ lp64["out"]["kernel"] * mask[..., None])
    with pytest.raises(ValueError, match="positions"):
        layer.apply(params, *_j(x, mask))


def test_prelu_slope():
    m = at.PReLU()
    p = m.init(jax.random.key(0), jnp.zeros(3))
    x = jnp.array([-2.0, 0.0, 3.0])
    assert np.array_equal(m.apply(p, x), [-0.5, 0.0, 3.0])


def test_graphs_keep_the_input_dtype_and_any_leading_axes():
    """Half precision in, half precision out (no silent float32 promotion); ``base_kernel``
    takes any leading axes (``[..., N, 2]``), here none and one."""
    rng = np.random.default_rng(9)
    rel = rng.normal(size=(2, 3, 4, 2))
    mask = np.array([[1, 1, 1, 0], [1, 1, 0, 0]], float)
    seg = np.array([[0, 0, 1, 1], [0, 1, 1, 1]])
    h = jnp.bfloat16
    assert gr.pair_mask(jnp.asarray(mask, h), jnp.asarray(seg)).dtype == h
    assert gr.base_kernel(jnp.asarray(rel[0, 0], h), jnp.asarray(mask[0], h)).dtype == h
    assert gr.base_adjacency(jnp.asarray(rel, h), jnp.asarray(mask, h)).dtype == h
    assert gr.normalized_adjacency(jnp.abs(jnp.asarray(rel[:, 0, :, :1] * rel[:, 0, None, :, 0],
                                                      h)), jnp.asarray(mask, h)).dtype == h
    for lead in ((), (3,)):
        r = rel[0, 0] if not lead else rel[0]
        m = mask[0] if not lead else np.broadcast_to(mask[0], (3, 4))
        _close(gr.base_kernel(*(jnp.asarray(x, jnp.float32) for x in (r, m))),
               _np_base_kernel(r, m))


def test_segments_without_a_bias_in_a_small_group_against_numpy():
    """Packed rows (``seg``) of a small group and no logit bias: a query's keys are its own
    window's real nodes (the route that honours ``seg``)."""
    q, k, v, mask = _qkv(12, M=at.SMALL_GROUP - 1)
    seg = np.array([[0, 0, 0, 1, 1, 1]] * 3)
    expect = np.einsum("ghmn,gnhc->gmhc", _np_adjacency(q, k, mask, None, seg), v)
    _close(at.attention_aggregate(*_j(q, k, v, mask), seg=jnp.asarray(seg)), expect)


@pytest.mark.parametrize("M", [5, at.SMALL_GROUP + 2])  # the small route and the batched one
def test_attention_keeps_the_input_dtype_forward_and_backward(M):
    """Half precision in, half precision out, on both routes of ``attention_aggregate`` and
    for its gradients (the small route's scale once promoted it to float32)."""
    q, k, v, mask = (jnp.asarray(x, jnp.bfloat16) for x in _qkv(11, M=M))
    assert at.attention_aggregate(q, k, v, mask).dtype == jnp.bfloat16
    f = lambda *a: jnp.sum(at.attention_aggregate(*a, mask).astype(jnp.float32))
    assert all(g.dtype == jnp.bfloat16 for g in jax.grad(f, argnums=(0, 1, 2))(q, k, v))


def test_kernel_and_normalisation_each_honour_the_segments():
    """Each of ``base_kernel`` and ``sym_normalize`` keeps pairs of different windows apart
    on its own (``base_adjacency`` applies both), and a real row's degree may be below 1."""
    rng = np.random.default_rng(10)
    rel = rng.normal(size=(1, 5, 2))
    mask = np.ones((1, 5))
    seg = np.array([[0, 0, 1, 1, 1]])
    want = _np_base_kernel(rel, mask) * _np_pair_mask(mask, seg)
    got = gr.base_kernel(jnp.asarray(rel, jnp.float32), jnp.asarray(mask, jnp.float32),
                         jnp.asarray(seg))
    _close(got, want)
    a = rng.uniform(0.01, 0.2, size=(1, 5, 5))  # row sums in (0, 1): no self loops here
    want = _np_sym_normalize(a * _np_pair_mask(mask, seg), mask)
    got = gr.sym_normalize(jnp.asarray(a, jnp.float32), jnp.asarray(mask, jnp.float32),
                           jnp.asarray(seg))
    _close(got, want)
    assert np.all(a.sum(-1) < 1.0)
