"""Issue 49: the KAGT encoder fine-tuned end to end with its learned set
(``kagt_jax.training.set_finetune``), on the committed hotel run and its served set."""

from pathlib import Path

import jax
import numpy as np
import pytest

from kagt_jax.config import run_data_config
from kagt_jax.data import load_split
from kagt_jax.evaluation.evaluate import SampleSetSource, evaluate_split
from kagt_jax.model.sample_set import SampleSetNet, cv_plus
from kagt_jax.training.rundir import load_run_variables
from kagt_jax.training.sample_set import best_of_k, extract, load_sample_set
from kagt_jax.training.set_finetune import FinetuneConfig, finetune_set, save_finetuned

REPO = Path(__file__).resolve().parents[2]
RUN = REPO / "results" / "runs" / "hotel-st_graph-a0.3-s0-rb_tables"


@pytest.fixture(scope="module")
def hotel():
    cfg, v = load_run_variables(RUN)
    sv, sc = load_sample_set(RUN)
    dc = run_data_config(cfg)
    # windows of at most 8 pedestrians: one bucket, one shape to compile
    small = lambda s, k: s.subset(np.flatnonzero(s.n <= 8)[:k])
    tr = small(load_split("hotel", "train", dc), 40)
    va = small(load_split("hotel", "val", dc), 60)
    return cfg, v, sv, sc, dc, tr, va


def test_epoch_zero_scores_as_the_fit_and_a_zero_rate_freezes_the_backbone(hotel):
    """Epoch 0 is the committed pair, scored as the set's fit scores it (``extract``, the
    head on flat arrays, ``best_of_k``); with ``lr_backbone = 0`` the backbone comes back bit
    for bit; the kept epoch is the one of the lowest val ADE + FDE."""
    cfg, v, sv, sc, dc, tr, va = hotel
    arr = extract(cfg.model, v, va, dc)
    net = SampleSetNet(sc.k, sc.hidden, dc.pred_len, sc.depth)
    tracks = cv_plus(net.apply({"params": sv["params"]}, arr["feats"], sv["mean"], sv["std"]),
                     arr["v"])
    ade, fde = (np.asarray(x).mean() for x in best_of_k(tracks, arr["gt"], sc.k))
    ft = FinetuneConfig(epochs=2, lr_backbone=0.0, lr_head=1e-2, nodes=128)
    v2, s2, rep = finetune_set(cfg, v, sv, sc, ft, tr, va, log=None)
    assert rep["start"]["val_ade"] == pytest.approx(ade, abs=1e-5)
    assert rep["start"]["val_fde"] == pytest.approx(fde, abs=1e-5)
    for a, b in zip(jax.tree.leaves(v["params"]), jax.tree.leaves(v2["params"]), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    hist = rep["history"]
    assert len(hist) == 3 and hist[1]["val_ade"] != hist[0]["val_ade"]  # the head learned
    best = min(hist, key=lambda h: h["val_ade"] + h["val_fde"])
    assert rep["best_epoch"] == best["epoch"]


def test_a_finetuned_pair_saved_as_a_run_evaluates_as_it_was_chosen(hotel, tmp_path):
    """The backbone moves with a rate above 0; the saved folder loads like a committed run
    with its set, and the evaluation's sampler scores it on val as the loop chose it."""
    cfg, v, sv, sc, dc, tr, va = hotel
    ft = FinetuneConfig(epochs=1, lr_backbone=1e-3, lr_head=1e-3, nodes=128)
    # trained on the val windows themselves (a test of the mechanics): epoch 1 must win there,
    # so the moved backbone is the one kept
    v2, s2, rep = finetune_set(cfg, v, sv, sc, ft, va, va, log=None)
    assert rep["best_epoch"] == 1, rep["history"]
    moved = [not np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
             zip(jax.tree.leaves(v["params"]), jax.tree.leaves(v2["params"]), strict=True)]
    assert any(moved)
    out = save_finetuned(tmp_path / "ft", RUN, v2, s2, rep)
    cfg3, v3 = load_run_variables(out)
    s3, sc3 = load_sample_set(out)
    assert cfg3 == cfg and sc3 == sc
    got = evaluate_split(SampleSetSource((cfg3.model, v3), (s3, sc3)), va, sc.k,
                         jax.random.PRNGKey(0), dc, metrics=())
    assert got["ade"].mean() == pytest.approx(rep["val_ade"], abs=1e-5)
    assert got["fde"].mean() == pytest.approx(rep["val_fde"], abs=1e-5)


def test_a_scratch_start_reinitialises_both_and_keeps_the_standardisation(hotel):
    """``init = "scratch"``: the backbone's and the head's parameters are fresh (same tree,
    shapes and dtypes, other values), BatchNorm statistics 0 / 1, the head's feature
    standardisation the fit's; a short fine-tune from it runs and reports epoch 0 as the
    fresh pair's (far from the committed set's)."""
    from kagt_jax.model.network import model_of
    from kagt_jax.training.set_finetune import scratch_start

    cfg, v, sv, sc, dc, tr, va = hotel
    model = model_of(cfg.model, dc.pred_len)
    v2, s2 = scratch_start(model, v, sv, sc, dc.pred_len, seed=0)
    for new, old in ((v2["params"], v["params"]), (s2["params"], sv["params"])):
        a, b = jax.tree_util.tree_leaves(new), jax.tree_util.tree_leaves(old)
        assert jax.tree_util.tree_structure(new) == jax.tree_util.tree_structure(old)
        assert [(x.shape, x.dtype) for x in a] == [(np.shape(y), np.asarray(y).dtype) for y in b]
        assert not any(np.array_equal(np.asarray(x), np.asarray(y))
                       for x, y in zip(a, b, strict=True)
                       if np.size(x) > 1)
    for path, x in jax.tree_util.tree_leaves_with_path(v2["batch_stats"]):
        np.testing.assert_array_equal(np.asarray(x), 1.0 if path[-1].key == "var" else 0.0)
    np.testing.assert_array_equal(np.asarray(s2["mean"]), np.asarray(sv["mean"]))
    np.testing.assert_array_equal(np.asarray(s2["std"]), np.asarray(sv["std"]))
    _, _, rep = finetune_set(cfg, v, sv, sc, FinetuneConfig(epochs=1, init="scratch"), tr, va,
                             log=None)
    _, _, ref = finetune_set(cfg, v, sv, sc, FinetuneConfig(epochs=0), tr, va, log=None)
    assert rep["start"]["val_ade"] > ref["start"]["val_ade"] + 0.1  # a fresh pair, not the fit
    assert len(rep["history"]) == 2 and np.isfinite(rep["history"][1]["train_loss"])
    with pytest.raises(ValueError, match="init must be"):
        finetune_set(cfg, v, sv, sc, FinetuneConfig(epochs=0, init="nope"), tr, va, log=None)
