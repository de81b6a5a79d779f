import pytest

from tests.server.live_runtime import LiveRuntime


@pytest.fixture
def make_live(tmp_path):
    """LiveRuntime(tmp_path, **settings), closed after the test whatever its outcome."""
    made: list[LiveRuntime] = []

    def make(**settings):
        made.append(LiveRuntime(tmp_path, **settings))
        return made[-1]

    yield make
    for live in made:
        live.runtime.close()
