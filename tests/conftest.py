"""Fixtures shared by the test modules."""

import os

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


@pytest.fixture(scope="session")
def vf():
    """The shipped Air3D value function, loaded once for the session. Shared: a test may query it
    (its caches, the numpy copy's buffers and kept passes, change no answer) but not change it; a
    test that changes its value function loads its own. A module about another model defines its
    own ``vf``, which takes precedence there."""
    from filters import load_value_function

    return load_value_function("air3d")


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster of 2 CPUs for a test module (the Ray tests skip where ray is missing)."""
    from filters.assurance.backend import RayBackend

    backend = RayBackend(num_cpus=2)
    assert backend.cpus() == 2
    yield backend
    backend.close()
