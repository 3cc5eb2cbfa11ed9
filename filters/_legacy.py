"""The module names of release 0.1, kept for one release as aliases of their new homes.

``import filters.verify`` and ``python -m filters.verify`` still work: the old name resolves to the
new module (the same module object, so patches and ``isinstance`` checks agree) with a
:class:`DeprecationWarning` that names the new one. Names that left an old module for another
(:data:`MOVED_NAMES`) still resolve through the old module name, with the same warning. The
aliases go in the release after 0.2.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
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
        warnings.warn(
            f"{old_name}.{name} is now {target}; the old name goes in the release after 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        home, _, attribute = target.rpartition(".")
        return getattr(importlib.import_module(home), attribute)

    module.__getattr__ = __getattr__


class _AliasLoader(importlib.abc.Loader):
    """Loads an old name as the module of its new name; ``get_code`` serves ``python -m OLD``."""

    def __init__(self, new_name: str):
        self.new_name = new_name

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        module = importlib.import_module(self.new_name)
        _serve_moved_names(module, spec.name)
        return module

    def exec_module(self, module: ModuleType) -> None:
        """Nothing to run: the new module ran when it was imported."""

    def get_code(self, fullname: str):
        spec = importlib.util.find_spec(self.new_name)
        return spec.loader.get_code(self.new_name)


class _RenamedModuleFinder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        new_name = RENAMED_MODULES.get(fullname)
        if new_name is None:
            return None
        warnings.warn(
            f"{fullname} is now {new_name}; the old name goes in the release after 0.2",
            DeprecationWarning,
            stacklevel=2,
        )
        # the new module's file as origin: ``python -m OLD`` puts it in sys.argv[0], where argparse reads its name
        origin = importlib.util.find_spec(new_name).origin
        return importlib.machinery.ModuleSpec(fullname, _AliasLoader(new_name), origin=origin)


def install() -> None:
    """Put the finder on ``sys.meta_path`` once (idempotent)."""
    if not any(isinstance(finder, _RenamedModuleFinder) for finder in sys.meta_path):
        sys.meta_path.append(_RenamedModuleFinder())
