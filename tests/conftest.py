import os
from pathlib import Path

import pytest

# Two CPU devices for the sharding tests, kept beside any flag the caller set (CI runs the
# numerics tests again under XLA_FLAGS=--xla_cpu_max_isa=..., docs/decisions.md).
if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_force_host_platform_device_count=2").strip()

from kagt_jax.data import resolve_data_root  # noqa: E402


@pytest.fixture(scope="session")
def data_root():
    return resolve_data_root()


@pytest.fixture(autouse=True, scope="session")
def _cache(tmp_path_factory):
    # Tests use their own cache folder so they never depend on a user's cache.
    os.environ["KAGT_CACHE_DIR"] = str(tmp_path_factory.mktemp("kagt-cache"))
    # The persistent compilation cache, fresh per test session: the many small training runs
    # of the suite compile the same programs again and again (each train() call jits anew).
    from kagt_jax.runtime import enable_compile_cache

    # Under pytest-xdist (pyproject's addopts: two workers) the workers share one compile
    # cache, as the study's two trainers share theirs, so a program compiled by one is not
    # compiled again by the other; the CLI processes the tests start use it too.
    base = tmp_path_factory.getbasetemp()
    shared = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "xla-shared"
    # KAGT_TEST_COMPILE_CACHE: one cache kept across test sessions (the mutation run's many
    # short sessions: scripts/mutation.py)
    shared = Path(os.environ.get("KAGT_TEST_COMPILE_CACHE") or shared)
    shared.mkdir(parents=True, exist_ok=True)
    os.environ["KAGT_COMPILE_CACHE"] = str(shared)
    enable_compile_cache(str(shared))


# pytest-xdist (pyproject: -n 2 --dist loadgroup): a file's tests stay in one worker, so its
# module fixtures are built once, except in these files, whose tests are independent and
# long enough to be worth spreading over both workers.
SPREAD = {"test_train.py", "test_pretrained.py", "test_base.py", "test_golden.py", "test_kagt.py",
          "test_readme.py", "test_forecaster.py", "test_faults.py",
          "test_iid.py", "test_packing.py"}


# The longest files kept in one worker go first: xdist hands out work in collection order, and
# a long group dealt last leaves the other worker idle at the end (the Ray file's module
# fixtures alone are over a minute).
FIRST = ("test_ray_backend.py", "test_results.py", "test_own_data.py", "test_runtime.py")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name not in SPREAD:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(FIRST)))  # stable: else as found


# KAGT_TEST_COMPILE_REPORT=DIR: each test's time in JAX's tracing, lowering and XLA compiles
# (jax.monitoring's duration events), one JSON per worker in DIR (docs/testing.md, "Where the
# suite's time goes"; scripts/suite_compile_report.py sums them). Off by default.
_COMPILE = {"test": None, "by_test": {}}


def _on_duration(event, secs, **_):
    t = _COMPILE["test"]
    if t is not None and event.startswith("/jax/core/compile/"):
        d = _COMPILE["by_test"].setdefault(t, {})
        name = event.rsplit("/", 1)[-1]
        d[name] = d.get(name, 0.0) + secs
        if name == "backend_compile_duration":
            d["programs"] = d.get("programs", 0) + 1


def pytest_configure(config):
    if os.environ.get("KAGT_TEST_COMPILE_REPORT"):
        import jax

        jax.monitoring.register_event_duration_secs_listener(_on_duration)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _COMPILE["test"] = item.nodeid
    yield
    _COMPILE["test"] = None


def pytest_sessionfinish(session, exitstatus):
    out = os.environ.get("KAGT_TEST_COMPILE_REPORT")
    if out and _COMPILE["by_test"]:
        import json

        Path(out).mkdir(parents=True, exist_ok=True)
        name = os.environ.get("PYTEST_XDIST_WORKER", "main")
        (Path(out) / f"{name}.json").write_text(json.dumps(_COMPILE["by_test"], indent=1))
