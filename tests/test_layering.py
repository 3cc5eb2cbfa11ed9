"""The layers of the packages, read from the source: who may import whom.

``filters`` is layered by subpackage, each layer computed from the module's path:

- ground: ``filters.cli`` (the command lines' shared plugin argument) and ``filters._legacy``
  (the 0.1 module names); they import nothing of ``filters``. The 0.1 names' stub files
  (``filters/verify.py``, …) count as part of ``filters._legacy``: they import it alone;
- 1: ``filters.model`` (the value function);
- 2: ``filters.training``, ``filters.guard``, ``filters.viz``: each builds on the model alone and
  none imports another of the three;
- 3: ``filters.rl`` and ``filters.demos``;
- 4: ``filters.assurance``, on top.

``filters/__init__.py`` is the public face: it may import any layer, and no module of the package
imports it. ``safe_envs`` never imports ``filters``. No module imports upward, none of the modules
forms an import cycle, and no module reaches into a name another module keeps private.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from filters._legacy import RENAMED_MODULES

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("safe_envs", "filters")

GROUND = 0
#: the layer of each of filters' subpackages and root modules
LAYERS = {
    "filters.cli": GROUND,
    "filters._legacy": GROUND,
    "filters.model": 1,
    "filters.training": 2,
    "filters.guard": 2,
    "filters.viz": 2,
    "filters.rl": 3,
    "filters.demos": 3,
    "filters.assurance": 4,
}
#: the stub files of the 0.1 module names, which belong to ``filters._legacy``
LEGACY_STUBS = frozenset(RENAMED_MODULES)
#: the layer whose units may not import each other (siblings on the same footing)
SIBLING_FREE_LAYER = 2
PUBLIC_FACE = "filters"


@dataclass(frozen=True)
class Import:
    """One import statement's edge: ``importer`` imports ``target`` at ``line``."""

    importer: str
    target: str
    line: int

    def __str__(self) -> str:
        return f"{self.importer} (line {self.line}) imports {self.target}"


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def module_paths() -> dict[str, Path]:
    return {module_name(path): path for package in PACKAGES for path in sorted((ROOT / package).rglob("*.py"))}


def absolute_module(importer: str, path: Path, node: ast.ImportFrom) -> str:
    """The module an ``ImportFrom`` names, relative imports resolved against the importer."""
    if node.level == 0:
        return node.module or ""
    package = importer.split(".") if path.name == "__init__.py" else importer.split(".")[:-1]
    base = package[: len(package) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imports() -> list[Import]:
    """Every import (top-level or inside functions) of one of the packages' modules by another."""
    modules = module_paths()
    edges = []
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                module = absolute_module(name, path, node)
                targets = [module] + [f"{module}.{alias.name}" for alias in node.names]
            edges += [Import(name, target, node.lineno) for target in targets if target in modules and target != name]
    return edges


def import_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {name: set() for name in module_paths()}
    for edge in imports():
        graph[edge.importer].add(edge.target)
    return graph


def unit(module: str) -> str | None:
    """The layered unit a module of ``filters`` belongs to (None for the public face and outside)."""
    if module in LEGACY_STUBS:
        return "filters._legacy"
    return next((key for key in LAYERS if module == key or module.startswith(key + ".")), None)


def layer_violation(edge: Import) -> str | None:
    """Why ``edge`` breaks the layering, or None."""
    if not edge.importer.startswith("filters"):
        return None
    if edge.target == PUBLIC_FACE:
        return "the public face filters/__init__.py is for users; import the module that defines the name"
    if edge.importer == PUBLIC_FACE or not edge.target.startswith("filters."):
        return None
    source, target = unit(edge.importer), unit(edge.target)
    assert source is not None, f"{edge.importer} lies in no layer: give its subpackage one in LAYERS"
    assert target is not None, f"{edge.target} lies in no layer: give its subpackage one in LAYERS"
    if source == target:
        return None
    if LAYERS[target] > LAYERS[source]:
        return f"layer {LAYERS[source]} ({source}) imports upward, from layer {LAYERS[target]} ({target})"
    if LAYERS[target] == LAYERS[source] == SIBLING_FREE_LAYER:
        return f"{source} imports its sibling {target}: layer {SIBLING_FREE_LAYER} builds on the model alone"
    if LAYERS[source] == GROUND:
        return f"ground module {source} imports {target}: ground imports nothing of filters"
    return None


def test_every_module_of_filters_lies_in_a_layer():
    unplaced = [name for name in module_paths() if name.startswith("filters.") and unit(name) is None]
    assert not unplaced, f"modules in no layer (add their subpackage to LAYERS): {unplaced}"


def test_no_module_imports_upward_or_a_sibling_of_its_layer():
    broken = [f"{edge}: {why}" for edge in imports() if (why := layer_violation(edge))]
    assert not broken, "layering broken:\n" + "\n".join(broken)


def test_the_guard_imports_only_the_model():
    outside = [
        str(edge)
        for edge in imports()
        if unit(edge.importer) == "filters.guard"
        and edge.target.startswith("filters")
        and unit(edge.target) not in ("filters.guard", "filters.model", "filters.cli")
    ]
    assert not outside, "the guard must build on the model alone:\n" + "\n".join(outside)


@pytest.mark.parametrize(
    ("importer", "target", "broken"),
    [
        ("filters.guard.safety_filter", "filters.model.value_function", False),
        ("filters.guard.safety_filter", "filters.cli", False),
        ("filters.assurance.verify", "filters.guard.convention", False),
        ("filters.rl.train_agent", "filters.viz.plotting", False),
        ("filters", "filters.assurance.verify", False),
        ("filters.model.value_function", "filters.guard.convention", True),
        ("filters.guard.safety_filter", "filters.training.trainer", True),
        ("filters.viz.plotting", "filters.guard.convention", True),
        ("filters.demos.air3d", "filters.assurance.evaluate", True),
        ("filters.cli", "filters.model.value_function", True),
        ("filters.rl.agents", "filters", True),
        ("filters.verify", "filters._legacy", False),
        ("filters.verify", "filters.assurance.verify", True),
    ],
)
def test_the_layer_rule_itself(importer, target, broken):
    """The rule flags what it should (so that a green layering test means something)."""
    assert (layer_violation(Import(importer, target, 1)) is not None) == broken


def test_there_are_no_import_cycles_between_the_modules():
    graph = import_graph()
    # a package's __init__ re-exporting its submodules is no cycle of responsibilities
    edges = {a: {b for b in bs if not b.startswith(a + ".")} for a, bs in graph.items()}
    state: dict[str, int] = {}
    cycle: list[str] = []

    def visit(node: str, path: list[str]) -> bool:
        state[node] = 1
        for child in edges[node]:
            if state.get(child) == 1:
                cycle.extend(path[path.index(child) :] + [child] if child in path else [node, child])
                return True
            if state.get(child) is None and visit(child, [*path, child]):
                return True
        state[node] = 2
        return False

    for start in sorted(edges):
        if state.get(start) is None and visit(start, [start]):
            break
    assert not cycle, f"import cycle: {' -> '.join(cycle)}"


def test_the_simulator_never_imports_the_learner():
    offending = [
        str(edge) for edge in imports() if edge.importer.startswith("safe_envs") and edge.target.startswith("filters")
    ]
    assert not offending, "safe_envs imports filters:\n" + "\n".join(offending)
    script = (
        "import sys, numpy as np, gymnasium as gym, safe_envs\n"
        "for name in safe_envs.scenario_names():\n"
        "    env = gym.make(safe_envs.get_scenario(name).env_id, render_mode='rgb_array')\n"
        "    env.reset(seed=0); env.step(env.action_space.sample()); env.render(); env.close()\n"
        "assert not [m for m in sys.modules if m.split('.')[0] == 'filters'], 'filters was imported'\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, env={"SDL_VIDEODRIVER": "dummy"}
    )
    assert done.returncode == 0, done.stderr


# ----- private names ----------------------------------------------------------------------------
def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def private_names_defined(tree: ast.AST) -> set[str]:
    """The private names a module defines: functions, classes, assignments (attributes included),
    arguments and import aliases."""
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.arg):
            names.add(node.arg)
        elif isinstance(node, ast.alias):
            names.add(node.asname or node.name.split(".")[0])
    return {name for name in names if is_private(name)}


def private_module_outsider(importer: str, target: str) -> bool:
    """Whether ``target`` sits in a private module (``pkg._x``) that ``importer`` is outside ``pkg`` of."""
    parts = target.split(".")
    for index, part in enumerate(parts):
        if is_private(part):
            package = ".".join(parts[:index])
            return not (importer == package or importer.startswith(package + "."))
    return False


def private_uses() -> list[str]:
    """Where a module imports another module's private name, or reads a private attribute that
    another module of the packages defines (on anything but ``self``, ``cls`` or ``super()``)."""
    modules = module_paths()
    trees = {name: ast.parse(path.read_text()) for name, path in modules.items()}
    defined = {name: private_names_defined(tree) for name, tree in trees.items()}
    found = []
    for name, tree in trees.items():
        elsewhere = set().union(*(names for other, names in defined.items() if other != name)) - defined[name]
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                module = absolute_module(name, modules[name], node)
                if module not in modules or module == name:
                    continue
                for alias in node.names:
                    target = f"{module}.{alias.name}"
                    if target in modules:  # a submodule
                        if private_module_outsider(name, target):
                            found.append(f"{name} (line {node.lineno}) imports the private module {target}")
                    elif is_private(alias.name):
                        found.append(f"{name} (line {node.lineno}) imports {module}'s private {alias.name}")
                    elif private_module_outsider(name, module):
                        found.append(f"{name} (line {node.lineno}) imports from the private module {module}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name in modules and private_module_outsider(name, alias.name):
                        found.append(f"{name} (line {node.lineno}) imports the private module {alias.name}")
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and node.attr in elsewhere:
                receiver = node.value
                if isinstance(receiver, ast.Name) and receiver.id in ("self", "cls"):
                    continue
                if isinstance(receiver, ast.Call) and getattr(receiver.func, "id", None) == "super":
                    continue
                owners = sorted(other for other, names in defined.items() if node.attr in names)
                found.append(
                    f"{name} (line {node.lineno}) reads {ast.unparse(receiver)}.{node.attr}, "
                    f"private to {', '.join(owners)}"
                )
    return found


def test_no_module_reaches_into_another_modules_private_names():
    found = private_uses()
    assert not found, "private names used across modules (give them a public name):\n" + "\n".join(found)


def test_the_private_name_check_sees_imports_and_attributes():
    """The check itself: a private import and a private attribute of another module are found."""
    tree = ast.parse("from a import _hidden\nimport b\nb._secret()\nobj.public()\nself._own()\n")
    assert private_names_defined(tree) == {"_hidden"}
    assert private_names_defined(ast.parse("def _f(_x):\n    self._y = 1\n")) == {"_f", "_x", "_y"}
    assert private_module_outsider("safe_envs.core", "filters._legacy")
    assert not private_module_outsider("filters", "filters._legacy")
    assert not private_module_outsider("filters.guard.safety_filter", "filters.model.value_function")


# ----- the benchmarks ---------------------------------------------------------------------------
BENCHMARKS = ROOT / "benchmarks"


def benchmark_private_uses(sources: dict[str, str] | None = None) -> list[str]:
    """Where a benchmark script (``sources``: its path and text; default: every benchmarks/*.py)
    imports a private name or module of ``filters`` or ``safe_envs``, or reads a private attribute
    that one of their modules defines (on anything but ``self``, ``cls`` or ``super()``), by the
    rules of :func:`private_uses`: the benchmarks measure the packages through their public API."""
    if sources is None:
        sources = {str(path.relative_to(ROOT)): path.read_text() for path in sorted(BENCHMARKS.glob("*.py"))}
    packages_private = set().union(*(private_names_defined(ast.parse(p.read_text())) for p in module_paths().values()))
    found = []
    for where, source in sources.items():
        tree = ast.parse(source)
        theirs = packages_private - private_names_defined(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                module = node.module or ""
                if module.split(".")[0] not in PACKAGES:
                    continue
                for alias in node.names:
                    if private_module_outsider("benchmarks", f"{module}.{alias.name}"):
                        found.append(f"{where} (line {node.lineno}) imports the private {module}.{alias.name}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.split(".")[0] in PACKAGES and private_module_outsider("benchmarks", alias.name):
                        found.append(f"{where} (line {node.lineno}) imports the private module {alias.name}")
            elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Load) and node.attr in theirs:
                receiver = node.value
                if isinstance(receiver, ast.Name) and receiver.id in ("self", "cls"):
                    continue
                if isinstance(receiver, ast.Call) and getattr(receiver.func, "id", None) == "super":
                    continue
                found.append(f"{where} (line {node.lineno}) reads {ast.unparse(receiver)}.{node.attr}")
    return found


def test_no_benchmark_reads_a_private_name_of_the_packages():
    found = benchmark_private_uses()
    assert not found, "benchmarks reach into private names (use or add a public API):\n" + "\n".join(found)
    seen = benchmark_private_uses(
        {
            "example.py": (
                "from filters.guard.vector_wrapper import VectorEnvRows\nfrom filters.model.value_function import "
                "_prepare_x\nimport filters._legacy\nenvs._rows\nself._rows\nclass A:\n    def f(self):\n"
                "        self._mine = 1\nA()._mine\n"
            )
        }
    )
    assert seen == [
        "example.py (line 2) imports the private filters.model.value_function._prepare_x",
        "example.py (line 3) imports the private module filters._legacy",
        "example.py (line 4) reads envs._rows",
    ], seen


#: one job per file, one page per function (issue #44): the packages' limits
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 450, 80


def test_no_module_of_the_packages_is_longer_than_450_lines_nor_a_function_than_80():
    """A function's lines run from its first decorator to its last line; nested functions count
    in their enclosing one and on their own."""
    long = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            text = path.read_text(encoding="utf-8")
            name = path.relative_to(ROOT).as_posix()
            if len(text.splitlines()) > MAX_MODULE_LINES:
                long.append(f"{name}: {len(text.splitlines())} lines")
            for node in ast.walk(ast.parse(text)):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                    if node.end_lineno - first + 1 > MAX_FUNCTION_LINES:
                        long.append(f"{name}: {node.name} has {node.end_lineno - first + 1} lines")
    assert not long, "\n".join(long)
