from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_MAPS = REPO.parent / "shared" / "data" / "maps"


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
