from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

# Bytecode caching on, for this run and every process it starts: with
# PYTHONDONTWRITEBYTECODE set (some machines here set it) pytest re-compiles and
# re-rewrites ~420 modules on every run (collection 32 s, against 6 s with the cache),
# and each server, UGV and camera the tests start compiles the project again. The .pyc
# files go to __pycache__, which git ignores.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

pytest_plugins = ["tests.tools.timing"]

REPO = Path(__file__).resolve().parents[1]
SHARED_MAPS = REPO.parent / "shared" / "data" / "maps"


@pytest.fixture(scope="session")
def numba_cache_warm() -> Iterator[None]:
    """Every numba kernel the processes use, compiled (or loaded) once in this process
    before any test starts a server, a UGV or a documented command: they then load
    them from numba's on-disk cache (beside the sources) instead of compiling them
    each, at the same time, on a fresh clone's empty cache."""
    from experiments.executors import warm_up

    warm_up()
    yield


@pytest.fixture(autouse=True)
def _kernels_before_processes(request: pytest.FixtureRequest) -> None:
    """Tests that start processes (the integration tests, the documented commands) get
    the warm cache first; the in-process tests compile what they call, as before."""
    if request.node.get_closest_marker("integration") or request.node.path.name == "test_docs.py":
        request.getfixturevalue("numba_cache_warm")


@pytest.fixture
def shared_map_path():
    """Path of a map in the team folder's benchmark set; skips when the folder is absent."""

    def get(name: str) -> Path:
        path = SHARED_MAPS / f"{name}.map"
        if not path.is_file():
            pytest.skip(f"team folder map {path} is not present (../shared/data/maps)")
        return path

    return get


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
