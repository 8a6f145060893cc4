import numpy as np
import pytest

import symoden_bench  # noqa: F401  (first: chooses MUJOCO_GL before any test imports mujoco)


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    """Every test caches datasets in a temporary folder, never in the user's cache."""
    monkeypatch.setenv("SYMODEN_BENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture
def rng():
    return np.random.default_rng(20200426)
