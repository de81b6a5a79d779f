import pytest

from experiments.rig import System


@pytest.fixture
def system(tmp_path):
    """Server, UGV and camera processes (started by each test), always cleaned up."""
    s = System(tmp_path)
    try:
        yield s
    finally:
        s.close()
