"""The 0.1 module names (filters/_legacy.py and a stub file for each): each imports as its new
module, with a warning that names the new one, and reads off the package as it (``filters.verify``,
the package's ``__getattr__``); names that left an old module still resolve through it; ``python -m
OLD`` runs. No finder is put on ``sys.meta_path``."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import filters
from filters._legacy import MOVED_NAMES, RENAMED_MODULES

ROOT = Path(__file__).resolve().parents[1]
STUB_MARK = "from filters._legacy import forward"


def forget(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The module ``name`` as if never imported: no ``sys.modules`` entry, no attribute of its
    package; both as they were after the test (an old name left in ``sys.modules`` is the new
    module, under whose spec ``runpy.run_module(old name)`` in this process would refuse to run)."""
    package, _, attribute = name.rpartition(".")
    monkeypatch.setitem(sys.modules, name, None)  # records the entry (or its absence) for teardown
    del sys.modules[name]
    monkeypatch.setattr(sys.modules[package], attribute, None, raising=False)
    delattr(sys.modules[package], attribute)


def import_fresh(name: str, monkeypatch: pytest.MonkeyPatch) -> tuple[object, list[warnings.WarningMessage]]:
    """``name`` imported as if for the first time (as it was restored afterwards), and the warnings it gave."""
    forget(name, monkeypatch)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        module = importlib.import_module(name)
    return module, caught


@pytest.mark.parametrize(("old", "new"), list(RENAMED_MODULES.items()))
def test_an_old_module_name_is_its_new_module_and_warns(old, new, monkeypatch):
    module, caught = import_fresh(old, monkeypatch)
    assert module is importlib.import_module(new)
    assert module.__spec__.name == new  # the new module's own spec, untouched by the alias
    deprecations = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert any(old in message and new in message for message in deprecations), deprecations


def test_the_warning_points_at_the_import_statement(monkeypatch):
    forget("filters.verify", monkeypatch)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import filters.verify  # noqa: F401  (the import machinery's frames and the stub's are skipped)
    (warning,) = [w for w in caught if issubclass(w.category, DeprecationWarning)]
    assert warning.filename == __file__


@pytest.mark.parametrize(("old", "new"), list(RENAMED_MODULES.items()))
def test_an_old_module_name_reads_off_the_package_as_its_new_module(old, new, monkeypatch):
    short = old.removeprefix("filters.")
    forget(old, monkeypatch)
    with pytest.warns(DeprecationWarning, match=f"{old} is now {new}"):
        found = getattr(filters, short)
    assert found is importlib.import_module(new)
    assert getattr(filters, short) is found  # bound on the package: it warns once


def test_from_the_package_import_an_old_module_name(monkeypatch):
    forget("filters.value_function", monkeypatch)
    with pytest.warns(DeprecationWarning, match="filters.model.value_function"):
        from filters import value_function
    assert value_function.ValueFunction is filters.ValueFunction


def test_an_unknown_name_of_the_package_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_module"):
        filters.no_such_module  # noqa: B018


def test_each_old_name_has_its_stub_and_no_finder_is_installed():
    stubs = {f"filters.{path.stem}" for path in (ROOT / "filters").glob("*.py") if STUB_MARK in path.read_text()}
    assert stubs == set(RENAMED_MODULES)
    assert not [finder for finder in sys.meta_path if type(finder).__module__.startswith("filters")]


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
