"""Issue 49, a direction measured on validation: more candidate tracks than 20 (the five seeds'
sets, the scene seen at several rotations and mirrored), reduced to 20 by k-means.

The learned set's tracks live in each pedestrian's own frame (``agent_frame``: x along its
last heading), so the tracks of another seed's model, or of the whole scene rotated, are
directly comparable (a mirrored scene gives the mirror image: y -> -y undoes it). Each
pedestrian's candidates ``[C, T', 2]`` are reduced to 20 centroids by Lloyd's k-means from the
first seed's 20 tracks (deterministic), and scored best of 20 against the truth.

    python scripts/ensemble_probe.py --split val [--scenes eth,hotel] [--seeds 0,1,2,3,4]
        [--rotations 4] [--out results/ensemble/val.json]

Prints a table per scene (single seeds' mean, then each reducer) and writes the JSON. Model
selection reads ``--split val`` only; ``--split test`` scores what val chose.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from kagt_jax.config import SCENES, run_data_config
from kagt_jax.data import eval_plan, load_split, make_batch
from kagt_jax.model.network import model_of
from kagt_jax.model.sample_set import (
    agent_frame,
    basis_of,
    encoder_and_out,
    head_net,
    rotate,
    set_features,
)
from kagt_jax.provenance import provenance
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import load_sample_set
from kagt_repro.forecaster import folder_of


def _tracks_fn(model, net, obs_len):
    @jax.jit
    def fn(variables, set_vars, pos, rel, mask, theta, flip):
        c, s = jnp.cos(theta), jnp.sin(theta)
        f = jnp.where(flip, -1.0, 1.0)
        m = jnp.stack([jnp.stack([c, s]), jnp.stack([-s * f, c * f])]).astype(pos.dtype)
        pos_t, rel_t = pos @ m, rel @ m
        obs_rel, obs_pos = rel_t[:, :obs_len], pos_t[:, :obs_len]
        out, enc = encoder_and_out(model, variables, obs_rel, mask, obs_pos)
        feats = set_features(obs_rel, obs_pos, mask, out, enc)
        off = net.apply({"params": set_vars["params"]}, feats, set_vars["mean"],
                        set_vars["std"], basis_of(set_vars))  # [B, N, K, T', 2]
        v = rotate(obs_rel[:, -1], agent_frame(obs_rel))
        t = jnp.arange(1, off.shape[-2] + 1, dtype=off.dtype)[:, None]
        tracks = v[:, :, None, None, :] * t + off
        tracks = tracks * jnp.where(flip, jnp.array([1.0, -1.0]), jnp.array([1.0, 1.0]))
        # the truth in the untransformed scene's agent frame
        o_rel, o_pos = rel[:, :obs_len], pos[:, :obs_len]
        cs = agent_frame(o_rel)
        fut = (pos[:, obs_len:] - o_pos[:, -1:]).transpose(0, 2, 1, 3)
        return tracks, rotate(fut, cs[:, :, None])

    return fn


def candidates(scene: str, seeds, views, split_name: str):
    """``tracks [P, S * V * K, T', 2]`` (seed outer, view, then sample) and ``gt [P, T', 2]``."""
    per_seed, gt = [], None
    for seed in seeds:
        folder = folder_of("rb", scene, seed)
        cfg, variables = load_run_variables(folder)
        set_vars, set_cfg = load_sample_set(folder)
        data_cfg = run_data_config(cfg)
        split = load_split(scene, split_name, data_cfg)
        model = model_of(cfg.model, data_cfg.pred_len)
        net = head_net(set_cfg, data_cfg.pred_len)
        fn = _tracks_fn(model, net, data_cfg.obs_len)
        views_out, g_all = [], []
        for theta, flip in views:
            tr_v, g_v = [], []
            for idx, n_pad in eval_plan(split, data_cfg.eval_buckets, 1024, cap=False):
                b = make_batch(split, idx, n_pad)
                tr, g = jax.device_get(fn(variables, set_vars, b.pos, b.rel, b.mask,
                                          jnp.float32(theta), flip))
                real = np.asarray(b.mask) > 0
                tr_v.append(tr[real])
                g_v.append(g[real])
            views_out.append(np.concatenate(tr_v))
            g_all.append(np.concatenate(g_v))
        for g in g_all[1:]:
            assert np.allclose(g, g_all[0], atol=1e-4)
        if gt is not None:
            assert np.allclose(gt, g_all[0], atol=1e-4)
        gt = g_all[0]
        per_seed.append(np.concatenate(views_out, axis=1))  # [P, V * K, T', 2]
    return np.concatenate(per_seed, axis=1), gt


@jax.jit
def best_of(tracks, gt):
    d = jnp.sqrt(jnp.sum(jnp.square(tracks - gt[:, None]), -1))  # [P, K, T']
    return jnp.mean(jnp.min(jnp.mean(d, -1), -1)), jnp.mean(jnp.min(d[..., -1], -1))


def kmeans(cands, init, iters: int = 10, fde_weight: float = 0.0):
    """Per pedestrian: Lloyd's k-means of ``cands [P, C, T', 2]`` from ``init [P, K, T', 2]``
    on the flattened tracks (the last step weighted ``1 + fde_weight``); an emptied cluster
    keeps its centre."""
    w = jnp.ones(cands.shape[-2]).at[-1].add(fde_weight)[:, None]

    def step(c, _):
        d = jnp.sum(w * jnp.square(cands[:, :, None] - c[:, None]), (-1, -2))  # [P, C, K]
        a = jax.nn.one_hot(jnp.argmin(d, -1), c.shape[1])  # [P, C, K]
        n = jnp.sum(a, 1)  # [P, K]
        s = jnp.einsum("pck,pctx->pktx", a, cands)
        new = jnp.where(n[..., None, None] > 0, s / jnp.maximum(n, 1)[..., None, None], c)
        return new, None

    out, _ = jax.lax.scan(step, init, None, length=iters)
    return out


def kmedoids(cands, iters: int = 5, fde_weight: float = 0.0, k: int = 20):
    """Per pedestrian: k-medoids of ``cands [P, C, T', 2]`` under the per-track error that
    best of K scores (mean distance over the steps, plus ``fde_weight`` times the last
    step's): the first ``k`` candidates to start, then alternate (assign each candidate to
    its nearest medoid; each cluster's new medoid the member with the least summed error to
    the cluster). Returns ``[P, k, T', 2]``, tracks of the pool itself (no averaging)."""
    d = jnp.sqrt(jnp.sum(jnp.square(cands[:, :, None] - cands[:, None]), -1))  # [P, C, C, T']
    D = jnp.mean(d, -1) + fde_weight * d[..., -1]  # [P, C, C]
    med = jnp.broadcast_to(jnp.arange(k), (cands.shape[0], k))

    def step(med, _):
        to_med = jnp.take_along_axis(D, med[:, None, :], axis=2)  # [P, C, k]
        a = jax.nn.one_hot(jnp.argmin(to_med, -1), k)  # [P, C, k]
        cost = jnp.einsum("pck,pcj->pkj", a, D)  # [P, k, j]: cluster k's summed error to j
        member = jnp.transpose(a, (0, 2, 1)) > 0  # [P, k, j]
        cost = jnp.where(member, cost, jnp.inf)
        new = jnp.argmin(cost, -1)
        empty = ~jnp.any(member, -1)
        return jnp.where(empty, med, new), None

    med, _ = jax.lax.scan(step, med, None, length=iters)
    return jnp.take_along_axis(cands, med[:, :, None, None], axis=1)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--split", default="val", choices=("val", "test"))
    p.add_argument("--scenes", default=",".join(SCENES))
    p.add_argument("--seeds", default="0,1,2,3,4")
    p.add_argument("--rotations", type=int, default=4)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    R = a.rotations
    views = [(2 * np.pi * r / R, fl) for fl in (False, True) for r in range(R)]
    k = 20
    rows = {}
    for scene in a.scenes.split(","):
        t0 = time.time()
        cache = Path(f"/tmp/ensemble_probe-{a.split}-{scene}-{a.seeds}-{R}.npz")
        if cache.is_file():
            with np.load(cache) as z:
                cands, gt = z["cands"], z["gt"]
        else:
            cands, gt = candidates(scene, seeds, views, a.split)
            np.savez(cache, cands=cands, gt=gt)
        V = len(views)
        cj, gj = jnp.asarray(cands), jnp.asarray(gt)
        per = cj.reshape(cj.shape[0], len(seeds), V, k, *cj.shape[2:])
        res = {"n_peds": int(gt.shape[0])}
        single = [best_of(per[:, s, 0], gj) for s in range(len(seeds))]
        res["single"] = [float(np.mean([x[i] for x in single])) for i in (0, 1)]
        init = per[:, 0, 0]
        for name, sel in (("seeds", per[:, :, 0]), ("views", per[:, 0]), ("all", per)):
            c = sel.reshape(sel.shape[0], -1, *sel.shape[-2:])
            for fw in (0.0, 2.0):
                res[f"{name}_km{fw:g}"] = [float(x) for x in best_of(kmeans(c, init, 10, fw),
                                                                      gj)]
        for name, sel in (("seeds", per[:, :, 0]), ("views", per[:, 0])):
            c = sel.reshape(sel.shape[0], -1, *sel.shape[-2:])
            for fw in (0.0, 1.0):
                out = jnp.concatenate([kmedoids(c[i:i + 512], 5, fw) for i in
                                       range(0, c.shape[0], 512)])
                res[f"{name}_kmed{fw:g}"] = [float(x) for x in best_of(out, gj)]
        res["oracle_all"] = [float(x) for x in best_of(cj, gj)]
        rows[scene] = res
        print(f"{scene} ({res['n_peds']} peds, {time.time() - t0:.0f} s): "
              + "; ".join(f"{n} {v[0]:.4f}/{v[1]:.4f}" for n, v in res.items()
                          if n != "n_peds"), flush=True)
    names = [n for n in next(iter(rows.values())) if n != "n_peds"]
    avg = {n: [float(np.mean([r[n][i] for r in rows.values()])) for i in (0, 1)]
           for n in names}
    print("AVG: " + "; ".join(f"{n} {v[0]:.4f}/{v[1]:.4f}" for n, v in avg.items()))
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"split": a.split, "seeds": seeds, "rotations": R,
                                           "scenes": rows, "avg": avg,
                                           "provenance": provenance()}, indent=1) + "\n")


if __name__ == "__main__":
    main()
