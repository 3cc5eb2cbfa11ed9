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


@pytest.fixture(scope="session")
def air3d(vf):
    """The shipped Air3D value function under the name the modules about several models use
    (the same object as ``vf``; shared alike: query it, never change it)."""
    return vf


@pytest.fixture(scope="session")
def hri():
    """The shipped human–robot value function (the human's FRT), loaded once for the session;
    shared like ``vf``."""
    from filters import load_value_function

    return load_value_function("human_robot")


@pytest.fixture()
def gusty_cart():
    """The guide's gusty cart example (``docs/examples/gusty_cart.py``), imported as
    ``--plugin docs/examples/gusty_cart.py`` does; its scenario is unregistered afterwards."""
    import sys
    from pathlib import Path

    import safe_envs
    from filters.cli import import_plugin

    try:
        yield import_plugin(str(Path(__file__).resolve().parents[1] / "docs" / "examples" / "gusty_cart.py"))
    finally:
        if "gusty_cart" in safe_envs.scenario_names():
            safe_envs.unregister_scenario("gusty_cart")
        sys.modules.pop("gusty_cart", None)


@pytest.fixture(scope="module")
def cluster():
    """One local Ray cluster of 2 CPUs for a test module (the Ray tests skip where ray is missing)."""
    from filters.assurance.backend import RayBackend

    backend = RayBackend(num_cpus=2)
    assert backend.cpus() == 2
    yield backend
    backend.close()
