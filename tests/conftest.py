import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster of 2 CPUs for a test module (the Ray tests skip where ray is missing)."""
    from filters.assurance.backend import RayBackend

    backend = RayBackend(num_cpus=2)
    assert backend.cpus() == 2
    yield backend
    backend.close()
