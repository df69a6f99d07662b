"""Golden training numerics: a smoke training's per-epoch losses, bit for bit.

SGD amplifies rounding, so a change in the trainer's float operations (an op reordered, a
fused sum split) makes committed runs irreproducible long before any test of a single step
notices. This test pins the per-epoch ``train_loss``, ``train_nll``, ``train_mmd`` and
``val_loss`` of two short runs (the Base, and ST-Graph with the MMD term) to the float32
values in ``tests/golden/training_losses.json``, compared as exact hex floats.

A change that alters training numerics on purpose regenerates the file in its own commit,
which says so: ``KAGT_UPDATE_GOLDEN=1 python -m pytest tests/lib/test_golden.py``.
On another CPU (model name, family and model number), instruction set (``--xla_cpu_max_isa``)
or jax version than the one recorded in the file (``provenance.cpu_signature``), XLA picks
other kernels; there the test checks the numbers to ``CROSS_ISA_RTOL`` relative instead of bit
for bit. (The model name alone is not enough: two "AMD EPYC" hosts, one AVX2 and one AVX-512,
differ by one ulp in one loss even with the second capped to AVX2.) That bound is 7.5 times the
largest difference measured between the recording machine's numbers and four instruction sets
by ``python scripts/isa_spread.py`` (first on the AVX2 AMD box, ``results/isa_spread.json``;
again on the AVX-512 AMD box that recorded today's file, ``results/isa_spread_avx512.json``;
docs/decisions.md, "Tests on any CPU").
"""

import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest

from kagt_jax.config import Config
from kagt_jax.provenance import cpu_signature
from kagt_jax.training.loop import train

GOLDEN = Path(__file__).resolve().parents[1] / "golden" / "training_losses.json"
KEYS = ("train_loss", "train_nll", "train_mmd", "val_loss")
CROSS_ISA_RTOL = 5e-6  # 7.5x the largest measured, 6.6e-7 (results/isa_spread.json)
# The recorded runs' shapes, kept literal: the golden file holds what these trained. They are
# configs/smoke.toml's (test_smoke_shapes_are_the_golden_shapes), which the suite's other
# small runs use, so all of them share one compilation.
SMOKE = Config(scene="eth").replace(
    data={"buckets": (16, 64)},
    train={"epochs": 2, "max_train_windows": 192, "batch_size": 64, "pack_widths": (64,)},
)
# The committed study's KAGT reading (kagt_repro.readings "study"): its runs stay reproducible
STUDY = {"model": {"attn_act": "inner", "attn_distance": False, "spatial_norm": "bn"},
         "train": {"mmd_form": "squared"}}
RB = {"model": {"attn_act": "block", "attn_distance": True, "spatial_norm": "residual"},
      "train": {"mmd_form": "unsquared"}}  # the default reading ("rb")
CASES = {
    "base": SMOKE.replace(model={"variant": "base", **STUDY["model"]},
                          train={"alpha": 0.0, **STUDY["train"]}),
    "st_graph": SMOKE.replace(model={"variant": "st_graph", **STUDY["model"]},
                              train={"alpha": 0.3, **STUDY["train"]}),
    # The default reading (issue 18's choice), recorded when it became the default.
    "st_graph_rb": SMOKE.replace(model={"variant": "st_graph", **RB["model"]},
                                 train={"alpha": 0.3, **RB["train"]}),
    # The Base under the new defaults: the readings do not touch it (same numbers as "base").
    "base_defaults": SMOKE.replace(model={"variant": "base"}, train={"alpha": 0.0}),
}


def _machine() -> dict:
    """The recording machine's identity: equal identities give equal floats."""
    return {**cpu_signature(), "jax": jax.__version__}


def _hex(v):
    return None if v is None else float(np.float64(v)).hex()


def _losses(cfg, workdir) -> list[dict]:
    hist = train(cfg, workdir, progress=False)["history"]
    return [{k: _hex(h[k]) for k in KEYS} for h in hist]


@pytest.mark.parametrize("name", list(CASES))
def test_training_losses_match_golden(name, tmp_path):
    got = _losses(CASES[name], tmp_path / name)
    if os.environ.get("KAGT_UPDATE_GOLDEN"):
        data = json.loads(GOLDEN.read_text()) if GOLDEN.is_file() else {}
        data["recorded_on"] = _machine()
        data.setdefault("cases", {})[name] = got
        GOLDEN.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
        pytest.skip(f"golden losses of {name} rewritten")
    data = json.loads(GOLDEN.read_text())
    want = data["cases"]["base" if name == "base_defaults" else name]
    assert len(got) == len(want) == CASES[name].train.epochs
    if data["recorded_on"] == _machine():
        assert got == want, f"{name}: per-epoch losses differ from tests/golden (bit for bit)"
    else:  # another CPU or jax: XLA's kernels may differ, the numbers must still be close
        for g, w in zip(got, want, strict=True):
            for k in KEYS:
                if w[k] is None:
                    assert g[k] is None
                else:
                    np.testing.assert_allclose(float.fromhex(g[k]), float.fromhex(w[k]),
                                               rtol=CROSS_ISA_RTOL, err_msg=f"{name} {k}")


def test_smoke_shapes_are_the_golden_shapes():
    """configs/smoke.toml (the install check, and the shapes of every small training run in the
    suite, tests/smoke_config.py) trains with the golden runs' shapes; an edit to either one
    shows here, not as a slower suite or a golden mismatch."""
    from smoke_config import SMOKE as SUITE

    def shapes(c):
        return (c.data.buckets, c.train.batch_size, c.train.max_train_windows, c.train.epochs,
                c.train.pack_widths)

    assert shapes(SUITE) == shapes(SMOKE)
    assert SUITE.replace(scene=SMOKE.scene) == SMOKE


def test_xla_isa_reads_the_cap_and_never_raises_above_the_cpu():
    """The signature's ISA is the cap of ``--xla_cpu_max_isa`` where it is older than the CPU's
    own and the CPU's otherwise: a cap cannot lend a CPU instructions it lacks."""
    from kagt_jax.provenance import _ISAS, xla_isa

    native = xla_isa("")
    names = [n for n, _ in _ISAS]
    assert native in names  # every x86-64 CPU XLA runs on has SSE4.2
    for cap in names:
        want = cap if names.index(cap) < names.index(native) else native
        assert xla_isa(f"--xla_foo=1 --xla_cpu_max_isa={cap}") == want


def test_benchmarks_label_the_cpu_with_its_generation_and_isa(monkeypatch):
    """A benchmark's ``"cpu"`` names the model, family, model number and targeted ISA, so
    that two boxes sold under one model name (a Zen 3 with AVX2, a Zen 5 with AVX-512) are
    told apart in docs/benchmarks.md, and a capped run says so."""
    from kagt_jax.provenance import cpu_label, cpu_model, cpu_signature

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=SSE4_2")
    sig = cpu_signature()
    label = cpu_label()
    assert label.startswith(cpu_model())
    if sig["family"] != "?":
        assert f"family {sig['family']}, model {sig['model']}, SSE4_2)" in label
