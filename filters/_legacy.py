"""The module names of release 0.1, kept through 0.2 as aliases of their new homes; they go in 0.3.

Each old name is a stub file where the old module was (``filters/verify.py``, …) that calls
:func:`forward`. ``import filters.verify`` gives the new module itself (the same object, so patches
and ``isinstance`` checks agree) with a :class:`DeprecationWarning` that names the new one, and
``python -m filters.verify`` runs the new module's command. ``filters.verify`` read off the package
without an import (0.1's ``import filters`` imported some of these modules) resolves through the
package's module ``__getattr__`` (PEP 562, :func:`package_attribute`), with the same warning.
Names that left an old module for another (:data:`MOVED_NAMES`) still resolve through the old
module name, with the same warning. Nothing here touches the import system (``sys.meta_path``),
and the new modules keep their own ``__spec__``; so, in a process that has imported an old name,
``runpy.run_module(old name)`` finds the new module's spec and refuses to run it under the old
name (``python -m OLD`` starts afresh and runs).
"""

from __future__ import annotations

import importlib
import runpy
import sys
import warnings
from types import ModuleType

#: old module name → new module name
RENAMED_MODULES: dict[str, str] = {
    "filters.network": "filters.model.network",
    "filters.numpy_network": "filters.model.numpy_network",
    "filters.model_io": "filters.model.file_format",
    "filters.value_function": "filters.model.value_function",
    "filters.convention": "filters.guard.convention",
    "filters.safety_filter": "filters.guard.safety_filter",
    "filters.statistics": "filters.assurance.statistics",
    "filters.rollouts": "filters.assurance.rollouts",
    "filters.falsify": "filters.assurance.falsify",
    "filters.verify": "filters.assurance.verify",
    "filters.validation": "filters.assurance.grid_agreement",
    "filters.grid_solver": "filters.assurance.grid_solver",
    "filters.evaluate": "filters.assurance.evaluate",
    "filters.reporting": "filters.assurance.reporting",
    "filters.agents": "filters.rl.agents",
    "filters.train_agent": "filters.rl.train_agent",
    "filters.plotting": "filters.viz.plotting",
    "filters.plot_slices": "filters.viz.plot_slices",
}


#: old module name → {name it no longer holds → where that name lives now ("module.name")}
MOVED_NAMES: dict[str, dict[str, str]] = {
    "filters.numpy_network": {
        "BlasThreadLimit": "filters.model.blas_threads.BlasThreadLimit",
        "worker_count": "filters.model.chunk_pool.worker_count",
    },
    "filters.verify": {
        "MAX_REJECTION_DRAWS": "filters.assurance.sampling.MAX_REJECTION_DRAWS",
        "violations": "filters.assurance.model_rollouts.accepted_but_contradicted",
    },
}


def deprecation(old_name: str) -> str:
    """The warning's words for the old module name ``old_name``."""
    return f"{old_name} is now {RENAMED_MODULES[old_name]}; the old name goes in 0.3"


def forward(old_name: str, run_name: str) -> None:
    """What the stub of ``old_name`` does: imported, it puts the new module in its place in
    ``sys.modules`` (the import statement then binds that module); run as ``python -m OLD``
    (``run_name`` ``"__main__"``), it runs the new module as the program."""
    if run_name == "__main__":
        # the stub is __main__ here, where Python's default filters show a DeprecationWarning
        warnings.warn(deprecation(old_name), DeprecationWarning, stacklevel=2)
        runpy.run_module(RENAMED_MODULES[old_name], run_name="__main__", alter_sys=True)
        return
    # stacklevel 3: past the stub to the import statement (the import machinery's frames are skipped)
    warnings.warn(deprecation(old_name), DeprecationWarning, stacklevel=3)
    sys.modules[old_name] = new_module(old_name)


def package_attribute(name: str) -> ModuleType:
    """``filters.<name>`` for an old module name read off the package: the new module (bound on
    the package, so that the warning comes once), else the usual AttributeError."""
    old_name = f"filters.{name}"
    if old_name not in RENAMED_MODULES:
        raise AttributeError(f"module 'filters' has no attribute {name!r}")
    warnings.warn(deprecation(old_name), DeprecationWarning, stacklevel=3)
    module = new_module(old_name)
    setattr(sys.modules["filters"], name, module)
    return module


def new_module(old_name: str) -> ModuleType:
    """The new home of ``old_name``, imported, serving the names that left ``old_name``."""
    module = importlib.import_module(RENAMED_MODULES[old_name])
    _serve_moved_names(module, old_name)
    return module


def _serve_moved_names(module: ModuleType, old_name: str) -> None:
    """Give ``module`` (the new home of ``old_name``) a module ``__getattr__`` that finds the names
    listed for ``old_name`` in :data:`MOVED_NAMES` where they live now, with a DeprecationWarning."""
    moved = MOVED_NAMES.get(old_name)
    if not moved or "__getattr__" in vars(module):
        return

    def __getattr__(name: str):
        target = moved.get(name)
        if target is None:
            raise AttributeError(f"module {module.__name__!r} has no attribute {name!r}")
        warnings.warn(f"{old_name}.{name} is now {target}; the old name goes in 0.3", DeprecationWarning, stacklevel=2)
        home, _, attribute = target.rpartition(".")
        return getattr(importlib.import_module(home), attribute)

    module.__getattr__ = __getattr__
