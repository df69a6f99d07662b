"""The package's layout: layers import only the layers below, no hidden circles, thin CLIs,
registries that everything reads, and one run-name type."""

import ast
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from kagt_jax.evaluation.metrics import METRICS, miss_rate, pedestrian_errors, summarize
from kagt_jax.model.sampling import SAMPLERS
from kagt_jax.names import RunName
from kagt_jax.registry import Registry
from kagt_jax.variants import VARIANTS

REPO = Path(__file__).resolve().parents[2]
PKG = REPO / "kagt_jax"
REPRO = REPO / "kagt_repro"  # the paper reproduction: imports the library, never the reverse
# Bottom to top; a module may import its own layer and those below it.
LAYERS = {"config": 0, "runtime": 0, "registry": 0, "variants": 0, "names": 0,
          "provenance": 0, "errors": 0, "pretrained": 0,
          "data": 1, "model": 2, "training": 3, "evaluation": 4,
          "commands": 6, "cli": 6, "__init__": 7}


def _layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else "__init__"]


def _imports(path: Path, packages=("kagt_jax",)):
    """``(module, top_level)`` for every import of ``packages`` in a file, outside strings
    and ``if TYPE_CHECKING:`` blocks."""
    tree = ast.parse(path.read_text())
    guarded = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            guarded.update(id(n) for n in ast.walk(node))
    top = {id(n) for n in tree.body}
    for node in ast.walk(tree):
        if id(node) in guarded:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for n in names:
            if n.split(".")[0] in packages:
                yield n, id(node) in top


def _modules():
    for p in sorted(PKG.rglob("*.py")):
        yield p, ".".join(p.relative_to(REPO).with_suffix("").parts)


def test_every_module_imports_only_its_layer_and_below():
    bad = [f"{m} imports {n}" for p, m in _modules() for n, _ in _imports(p)
           if n != "kagt_jax" and _layer(n) > _layer(m)]
    assert bad == []


def test_the_library_never_imports_the_reproduction():
    """``kagt_jax`` (data, model, training, evaluation, the user commands) stands alone;
    ``kagt_repro`` (tables, screening, claims, report, fault probe) builds on it."""
    bad = [f"{m} imports {n}" for p, m in _modules() for n, _ in _imports(p, ("kagt_repro",))]
    assert bad == []
    assert not (PKG / "study").exists()
    for name in ("study", "screen", "report", "forecast", "fault_probe"):
        assert not (PKG / "commands" / f"{name}.py").exists(), name
        assert (REPRO / "commands" / f"{name}.py").is_file(), name
    used = {n for p in sorted(REPRO.rglob("*.py")) for n, _ in _imports(p)}
    assert any(n.startswith("kagt_jax.") for n in used)


def test_the_library_tests_never_import_the_reproduction():
    """``pytest tests/lib`` checks the package alone: its tests (and the helpers and scripts
    they run) import ``kagt_jax``, never ``kagt_repro``; the reproduction's are tests/repro."""
    lib = sorted((REPO / "tests" / "lib").glob("*.py")) + sorted((REPO / "tests").glob("*.py"))
    scripts = {p for t in lib for p in (REPO / "scripts").glob("*.py")
               if f'"{p.name}"' in t.read_text()}  # run as a path: "scripts" / "x.py"
    bad = [f"{p.relative_to(REPO)} imports {n}" for p in lib + sorted(scripts)
           for n, _ in _imports(p, ("kagt_repro",))]
    assert bad == []
    assert scripts  # the migration script and the bundler are run by library tests
    assert sorted(p.name for p in (REPO / "tests" / "repro").glob("test_*.py"))


def test_the_library_quotes_no_issue_numbers():
    """The history (which issue asked for what) is docs/decisions.md's; the library's
    docstrings and comments say what the code does, and go stale less."""
    import re

    bad = [f"{p.relative_to(REPO)}:{i}" for p in sorted(PKG.rglob("*.py"))
           for i, line in enumerate(p.read_text().splitlines(), 1)
           if re.search(r"\b[Ii]ssues? \d+", line)]
    assert bad == []


def test_no_function_local_imports_of_the_package():
    # Function-local imports hid the two import circles. Only the commands (the top layer,
    # which nothing imports, so they cannot hide a circle) defer theirs, so that --help and a
    # bad flag answer before jax loads.
    local = [f"{m} imports {n} inside a function" for p, m in _modules()
             for n, top in _imports(p) if not top and _layer(m) < LAYERS["commands"]]
    assert local == []


def test_subpackages_name_their_api():
    subs = [PKG / s for s in ("data", "model", "training", "evaluation", "commands")]
    for init in [d / "__init__.py" for d in subs + [REPRO, REPRO / "commands"]]:
        assert init.is_file() and ast.get_docstring(ast.parse(init.read_text())), init


def test_bin_scripts_are_thin_wrappers():
    for p in sorted((REPO / "bin").glob("*.py")):
        text = p.read_text()
        assert "sys.path" not in text, p.name
        mods = {n for n, _ in _imports(p, ("kagt_jax", "kagt_repro"))}
        assert mods in ({f"kagt_jax.commands.{p.stem}"}, {f"kagt_repro.commands.{p.stem}"}), \
            p.name
        assert len(text.splitlines()) <= 12, p.name
    for d in ("scripts", "bench"):
        for p in sorted((REPO / d).glob("*.py")):
            assert "sys.path.insert" not in p.read_text(), p


def test_no_module_is_over_400_lines():
    """Issue 33 item 7: a module that grows past 400 lines is split by concept."""
    long = {str(p.relative_to(REPO)): n for d in (PKG, REPRO) for p in sorted(d.rglob("*.py"))
            if (n := len(p.read_text().splitlines())) > 400}
    assert not long, long


def test_run_names_format_and_parse():
    for rn in (RunName("eth", "st_graph", 0.3, 2), RunName("zara1", "base", 0.0, 0),
               RunName("hotel", "s_graph", 0.1, 1, "ra"), RunName("my-scene", "t_graph", 0.5, 3)):
        assert RunName.parse(str(rn)) == rn
    assert str(RunName("eth", "base", 0.0, 0)) == "eth-base-a0-s0"
    assert RunName("eth", "st_graph", 0.3, 2, "rb").row == "st_graph-a0.3-s2"
    assert RunName.parse("eth-nonsense-a0.3-s2") is None
    assert RunName.parse("not a run") is None
    committed = [p.name for p in (REPO / "results" / "runs").iterdir() if p.is_dir()]
    assert committed and all(str(RunName.parse(n)) == n for n in committed)


def test_registries_declare_once_and_name_the_known():
    r = Registry("thing")
    r.register("a", len, label="the a", size=3)
    assert list(r) == ["a"] and r["a"].size == 3 and r["a"].label == "the a"
    with pytest.raises(ValueError, match="declared twice"):
        r.register("a", len)
    with pytest.raises(ValueError, match="unknown thing 'b'; expected one of a"):
        r["b"]
    assert list(VARIANTS) == ["base", "s_graph", "t_graph", "st_graph"]
    assert list(SAMPLERS) == ["mc", "qmc", "coherent", "set"]


def test_miss_rate_hand_computed():
    # Two pedestrians, K = 2: one ends 0.5 m off with its best sample (a hit), the other 1.5 m
    # (a miss); a padded slot counts for nothing.
    gt = jnp.zeros((1, 12, 3, 2))
    pred = jnp.zeros((2, 1, 12, 3, 2))
    pred = pred.at[0, 0, -1, 0, 0].set(0.5).at[1, 0, -1, 0, 0].set(3.0)
    pred = pred.at[0, 0, -1, 1, 1].set(1.5).at[1, 0, -1, 1, 1].set(2.0)
    mask = jnp.asarray([[1.0, 1.0, 0.0]])
    np.testing.assert_array_equal(np.asarray(miss_rate(pred, gt, mask)), [[0.0, 1.0, 0.0]])
    errs = pedestrian_errors(pred, gt, mask)
    assert "miss_rate" in errs and "miss_rate" in METRICS
    m = np.asarray(mask) > 0
    s = summarize({k: np.asarray(v)[m] if np.ndim(v) == 2 else np.asarray(v)
                   for k, v in errs.items()})
    assert math.isclose(s["miss_rate"], 0.5)


REFUSALS = r"""
import sys
from kagt_jax.cli import run_cli
from kagt_jax.commands import predict, sweep, train
from kagt_repro.commands import report, screen, study
from kagt_jax.commands import data as data_cmd
out = []
for mod, argv in [(train, ["--model", "nope"]), (train, ["--scene", "mars"]),
                  (train, ["--epochs", "-3"]), (train, ["--config", "nope.toml"]),
                  (study, ["--help"]), (screen, ["--help"]),
                  (sweep, ["--help"]), (predict, ["--help"]), (report, ["--help"]),
                  (data_cmd, ["--help"])]:
    try:
        rc = run_cli(mod.main, argv)
    except SystemExit as e:
        rc = e.code
    out.append((mod.__name__.split(".")[-1], argv, rc, "jax" in sys.modules))
print(repr(out))
"""


def test_refused_command_lines_answer_before_jax_is_imported():
    """A command line that is refused (a wrong choice, an unknown scene, a bad value, a missing
    config) or only asks for --help needs no JAX: its answer comes in a fraction of a second,
    not after the ~2 s JAX import. (``bin/eval.py`` still imports JAX for its choices: its
    registries hold the metric and sampler functions.)"""
    import ast
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", REFUSALS], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = ast.literal_eval(r.stdout.strip().splitlines()[-1])
    assert [rc for *_, rc, _ in rows] == [2, 2, 2, 2, 0, 0, 0, 0, 0, 0], rows
    assert not any(jax for *_, jax in rows), rows
    assert "scene 'mars' not found" in r.stderr and "config file not found" in r.stderr
