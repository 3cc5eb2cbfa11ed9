"""The 0.1 module names (filters/_legacy.py): each imports as its new module, with a warning that
names the new one; names that left an old module still resolve through it; ``python -m OLD`` runs."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings

import pytest

from filters._legacy import MOVED_NAMES, RENAMED_MODULES


def import_fresh(name: str, monkeypatch: pytest.MonkeyPatch) -> tuple[object, list[warnings.WarningMessage]]:
    """``name`` imported as if for the first time (the cached entry restored afterwards), and the warnings it gave."""
    monkeypatch.delitem(sys.modules, name, raising=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(name)
    return module, caught


@pytest.mark.parametrize(("old", "new"), list(RENAMED_MODULES.items()))
def test_an_old_module_name_is_its_new_module_and_warns(old, new, monkeypatch):
    module, caught = import_fresh(old, monkeypatch)
    assert module is importlib.import_module(new)
    deprecations = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert any(old in message and new in message for message in deprecations), deprecations


@pytest.mark.parametrize(
    ("old_module", "name"), [(module, name) for module, names in MOVED_NAMES.items() for name in names]
)
def test_a_name_that_left_an_old_module_resolves_through_it_and_warns(old_module, name, monkeypatch):
    module, _ = import_fresh(old_module, monkeypatch)
    target = MOVED_NAMES[old_module][name]
    home, _, attribute = target.rpartition(".")
    with pytest.warns(DeprecationWarning, match=target):
        found = getattr(module, name)
    assert found is getattr(importlib.import_module(home), attribute)


def test_the_numpy_networks_old_helpers_resolve(monkeypatch):
    from filters.model.blas_threads import BlasThreadLimit
    from filters.model.chunk_pool import worker_count

    import_fresh("filters.numpy_network", monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from filters.numpy_network import BlasThreadLimit as old_limit
        from filters.numpy_network import worker_count as old_count
    assert old_limit is BlasThreadLimit and old_count is worker_count


def test_an_unknown_name_is_still_an_attribute_error(monkeypatch):
    module, _ = import_fresh("filters.numpy_network", monkeypatch)
    with pytest.raises(AttributeError, match="no_such_name"):
        module.no_such_name  # noqa: B018


@pytest.mark.parametrize(("old", "program"), [("filters.verify", "verify.py"), ("filters.evaluate", "evaluate.py")])
def test_python_m_an_old_name_runs_the_new_command(old, program):
    done = subprocess.run([sys.executable, "-m", old, "--help"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith(f"usage: {program}")
