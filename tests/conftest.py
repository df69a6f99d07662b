import os

import pytest

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

from kagt_jax.data import resolve_data_root  # noqa: E402


@pytest.fixture(scope="session")
def data_root():
    return resolve_data_root()


@pytest.fixture(autouse=True, scope="session")
def _cache(tmp_path_factory):
    # Tests use their own cache folder so they never depend on a user's cache.
    os.environ["KAGT_CACHE_DIR"] = str(tmp_path_factory.mktemp("kagt-cache"))
    # The persistent compilation cache, fresh per session: the many small training runs of
    # the suite compile the same programs again and again (each train() call jits anew).
    from kagt_jax.runtime import enable_compile_cache

    os.environ.pop("KAGT_COMPILE_CACHE", None)
    enable_compile_cache(os.environ["KAGT_CACHE_DIR"] + "/xla")
