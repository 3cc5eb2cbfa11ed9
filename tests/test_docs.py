"""The README and the docs say only what is true of the code.

- Every command in their code blocks (and every concrete command in their inline code) parses with
  the command's real argument parser: the CLI's ``main`` runs with ``parse_args`` intercepted right
  after parsing, so a flag, a choice or a scenario that the parser would refuse fails here.
- Every repository path, Markdown link and ``filters.`` / ``safe_envs.`` dotted name they cite exists.
- The README's tour and the quickstart run; the other Python blocks compile and their imports resolve.
- The model cards' printed commands parse, and the README's trust table matches the models' files.
- The worked scenario of the docs (``docs/examples/braking_wall.py``) trains, runs under the filter
  and agrees with its closed-form tube.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import os
import re
import runpy
import shlex
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safe_envs
from filters import SafetyFilterWrapper, load_value_function
from filters.training import TrainConfig, Trainer, export_model

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
README = ROOT / "README.md"
TEST_COMMAND = "SDL_VIDEODRIVER=dummy python -m pytest -q"  # CI runs the README's test command
#: the Markdown the tests read: the README and every docs page (not the built site)
PAGES = [README, *sorted(p for p in DOCS.rglob("*.md") if "_build" not in p.parts)]
#: top-level entries of the repository that a cited path may start with (outputs such as runs/ are not checked)
REPOSITORY_ROOTS = {
    "filters",
    "safe_envs",
    "benchmarks",
    "tests",
    "trained_models",
    "recipes",
    "docs",
    "figures",
    ".ci",
    "train_filter.py",
    "setup.py",
    "pyproject.toml",
    "README.md",
    "CHANGELOG.md",
}

sys.path.insert(0, str(DOCS / "_ext"))
import model_cards  # noqa: E402  (docs/_ext: the model cards' tables and commands)

try:
    import tomllib
except ImportError:  # Python 3.10
    tomllib = None


# ----- reading the pages ---------------------------------------------------------------------
@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    language: str
    text: str

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


FENCE = re.compile(r"^(`{3,})([^\n`]*)\n(.*?)^\1[ \t]*$", re.M | re.S)
INLINE = re.compile(r"(?<!`)`([^`\n]+(?:\n[^`\n]+)*?)`(?!`)")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def blocks(page: Path) -> list[Block]:
    text = page.read_text()
    return [
        Block(page, text.count("\n", 0, match.start()) + 2, match.group(2).strip(), match.group(3))
        for match in FENCE.finditer(text)
    ]


def prose(page: Path) -> str:
    """The page without its fenced blocks (inline code and links live here)."""
    return FENCE.sub("", page.read_text())


def inline_spans(page: Path) -> list[str]:
    return [" ".join(span.split()) for span in INLINE.findall(prose(page))]


def shell_blocks() -> list[Block]:
    return [b for page in PAGES for b in blocks(page) if b.language in ("bash", "sh", "shell", "console")]


def python_blocks() -> list[Block]:
    return [b for page in PAGES for b in blocks(page) if b.language == "python"]


# ----- commands ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    where: str
    argv: tuple[str, ...]
    cwd: Path
    python_path: tuple[Path, ...] = ()

    def __str__(self) -> str:
        return f"{self.where}: {shlex.join(self.argv)}"


def split_commands(text: str, where: str) -> Iterator[Command]:
    """The simple commands of a shell snippet: &&, ;, | and newlines split; VAR=value prefixes,
    ``export PYTHONPATH=…`` and ``cd DIR`` are followed."""
    cwd, python_path = ROOT, ()
    for line in text.replace("\\\n", " ").splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        tokens = list(lexer)
        segment: list[str] = []
        for token in [*tokens, ";"]:
            if token not in ("&&", "||", ";", "|", "&"):
                segment.append(token)
                continue
            assignments = {}
            while segment and re.fullmatch(r"[A-Z_][A-Z0-9_]*=.*", segment[0]):
                name, _, value = segment.pop(0).partition("=")
                assignments[name] = value
            paths = tuple(cwd / p for p in assignments.get("PYTHONPATH", "").split(":") if p)
            if segment[:1] == ["export"]:
                for item in segment[1:]:
                    name, _, value = item.partition("=")
                    if name == "PYTHONPATH":
                        python_path = tuple(cwd / p for p in value.split(":") if p)
            elif segment[:1] == ["cd"]:
                cwd = (cwd / segment[1]).resolve()
            elif segment[:1] == ["torchrun"]:  # torchrun [its options] SCRIPT ARGS: the script's own command line
                script = next(i for i, token in enumerate(segment) if token.endswith(".py"))
                yield Command(where, ("python", *segment[script:]), cwd, python_path + paths)
            elif segment:
                yield Command(where, tuple(segment), cwd, python_path + paths)
            segment = []


def is_placeholder(token: str) -> bool:
    """SCENARIO, DIR, MODULE, N: a syntax description, not a command to run."""
    return bool(re.fullmatch(r"[A-Z][A-Z_]*(\.[a-z]+)?", token)) or token.startswith("[")


def library_command(command: Command) -> bool:
    """Whether the command runs one of this library's command lines."""
    argv = command.argv
    if argv[0].startswith("param-reach-"):
        return True
    if argv[0] not in ("python", "python3") or len(argv) < 2:
        return False
    if argv[1] == "-m":
        return len(argv) > 2 and argv[2].split(".")[0] == "filters"
    return argv[1].endswith(".py")


def documented_commands() -> list[Command]:
    found = [c for block in shell_blocks() for c in split_commands(block.text, block.where)]
    for page in PAGES:
        for span in inline_spans(page):
            if re.match(r"(python3? (-m filters|train_filter\.py|benchmarks/)|param-reach-)", span):
                for command in split_commands(span, f"{page.relative_to(ROOT)} (inline)"):
                    bare = command.argv == (head(command),) or command.argv[:2] == ("python", head(command))
                    bare = bare or command.argv == ("python", "-m", head(command))
                    if library_command(command) and not bare and not any(is_placeholder(t) for t in command.argv):
                        found.append(command)
    return found


def card_commands() -> list[Command]:
    return [
        command
        for scenario in model_cards.SCENARIOS
        for text in model_cards.commands(scenario)
        for command in split_commands(text, f"model card {scenario}")
    ]


class Parsed(Exception):
    """Raised by the intercepted ``parse_args`` with what it parsed."""

    def __init__(self, namespace: argparse.Namespace):
        super().__init__("parsed")
        self.namespace = namespace


def console_scripts() -> dict[str, str]:
    if tomllib is None:
        pytest.skip("tomllib needs Python 3.11")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def extras() -> set[str]:
    if tomllib is None:
        pytest.skip("tomllib needs Python 3.11")
    return set(tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"])


@contextlib.contextmanager
def command_context(command: Command, argv: list[str], extra_path: tuple[Path, ...] = ()) -> Iterator[io.StringIO]:
    """sys.argv, sys.path, cwd and parse_args as the command would see them; the registry restored after."""
    original_parse = argparse.ArgumentParser.parse_args

    def parse_and_stop(self, args=None, namespace=None):
        raise Parsed(original_parse(self, args, namespace))

    saved_argv, saved_path, saved_cwd = sys.argv[:], sys.path[:], os.getcwd()
    saved_modules, saved_scenarios = set(sys.modules), set(safe_envs.scenario_names())
    stderr = io.StringIO()
    sys.argv = argv
    sys.path[:0] = [str(p) for p in (*command.python_path, *extra_path)]
    argparse.ArgumentParser.parse_args = parse_and_stop
    try:
        os.chdir(command.cwd)
        with contextlib.redirect_stderr(stderr), warnings.catch_warnings():
            # runpy's note that python -m of an imported module runs it afresh: what python -m does too
            warnings.filterwarnings("ignore", message=".*found in sys.modules", category=RuntimeWarning)
            yield stderr
    finally:
        argparse.ArgumentParser.parse_args = original_parse
        sys.argv, sys.path[:] = saved_argv, saved_path
        os.chdir(saved_cwd)
        for name in set(safe_envs.scenario_names()) - saved_scenarios:  # a plugin's scenario
            safe_envs.unregister_scenario(name)
        for name in set(sys.modules) - saved_modules:  # a plugin or a script's sibling: imported afresh next time
            origin = getattr(sys.modules[name], "__file__", None) or ""
            if origin.startswith((str(DOCS), str(ROOT / "benchmarks"))):
                del sys.modules[name]


def parse(command: Command) -> argparse.Namespace:
    """Run the command's CLI up to its parsed arguments; fail with the parser's message if it refuses."""
    argv = command.argv
    stderr = io.StringIO()
    try:
        if argv[0].startswith("param-reach-"):
            scripts = console_scripts()
            assert argv[0] in scripts, f"{argv[0]} is not a console command of pyproject.toml"
            module, _, function = scripts[argv[0]].partition(":")
            with command_context(command, [argv[0], *argv[1:]]) as stderr:
                getattr(importlib.import_module(module), function)()
        elif argv[1] == "-m":
            with command_context(command, [argv[2], *argv[3:]]) as stderr:
                runpy.run_module(argv[2], run_name="__main__", alter_sys=True)
        else:
            script = (command.cwd / argv[1]).resolve()
            assert script.is_file(), f"{script} does not exist"
            with command_context(command, [str(script), *argv[2:]], (script.parent,)) as stderr:
                runpy.run_path(str(script), run_name="__main__")
    except Parsed as parsed:
        return parsed.namespace
    except SystemExit as stop:
        if stop.code in (0, None):
            return argparse.Namespace()  # --help
        pytest.fail(f"{command}\nwas refused by its parser: {stderr.getvalue().strip() or stop}")
    pytest.fail(f"{command} finished without parsing any arguments")


def head(command: Command) -> str:
    """The console command, module or script a command runs."""
    argv = command.argv
    return argv[0] if argv[0].startswith("param-reach-") else argv[2] if argv[1] == "-m" else argv[1]


DOC_COMMANDS = documented_commands()


@pytest.mark.parametrize("command", [c for c in DOC_COMMANDS if library_command(c)], ids=str)
def test_every_documented_command_parses(command: Command) -> None:
    parse(command)


@pytest.mark.parametrize("command", card_commands(), ids=str)
def test_every_model_card_command_parses(command: Command) -> None:
    parse(command)


def test_the_command_check_catches_a_wrong_flag_choice_or_value() -> None:
    good = Command("self-test", ("python", "-m", "filters.assurance.verify", "air3d", "--samples", "10"), ROOT)
    assert parse(good).samples == 10
    for argv in (
        ("python", "-m", "filters.assurance.verify", "air3d", "--no-such-flag"),
        ("python", "-m", "filters.assurance.evaluate", "--scenario", "no_such_scenario"),
        ("param-reach-evaluate", "--episodes", "many"),
        ("python", "train_filter.py", "air3d", "--device", "tpu"),
        ("python", "benchmarks/falsify.py", "--starts", "4000", "--no-such-flag"),
    ):
        with pytest.raises(pytest.fail.Exception, match="refused by its parser"):
            parse(Command("self-test", argv, ROOT))


def test_the_documented_commands_cover_the_tools_and_every_console_command_is_named() -> None:
    heads = {head(c) for c in DOC_COMMANDS if library_command(c)}
    for needed in (
        "filters.assurance.verify",
        "filters.assurance.evaluate",
        "filters.demos",
        "filters.rl.train_agent",
        "train_filter.py",
        "benchmarks/falsify.py",
    ):
        assert needed in heads, f"no documented command runs {needed}"
    assert len([c for c in DOC_COMMANDS if library_command(c)]) > 30
    installation = (DOCS / "installation.md").read_text()
    for name, target in console_scripts().items():
        assert f"`{name}`" in installation, f"docs/installation.md does not name the console command {name}"
        module, _, function = target.partition(":")
        assert callable(getattr(importlib.import_module(module), function)), target


def test_pip_commands_name_real_extras_and_the_package_version() -> None:
    """``pip install '.[a,b]'`` and ``'param-reach[a]'`` name extras of pyproject.toml; a wheel's name its version."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"] if tomllib else pytest.skip("tomllib")
    checked = 0
    for command in DOC_COMMANDS:
        if command.argv[0] != "pip":
            continue
        for token in command.argv:
            requested = re.fullmatch(r"(?:\.|param-reach)\[([\w,-]+)\]", token)
            if requested:
                unknown = set(requested.group(1).split(",")) - set(project["optional-dependencies"])
                assert not unknown, f"{command}: no such extra {unknown}"
                checked += 1
            if token.endswith(".whl"):
                assert f"-{project['version']}-" in token, f"{command}: not the wheel of {project['version']}"
                checked += 1
    assert checked >= 3


def test_the_readme_is_short_and_keeps_ci_s_test_command() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines"
    assert TEST_COMMAND in lines, "the README's test command is what .ci/run runs"
    assert TEST_COMMAND in (ROOT / ".ci" / "run").read_text()


# ----- paths, links and names ------------------------------------------------------------------
PATH = re.compile(r"[\w.-]+(?:/[\w.*{},-]+)+/?(?::\d+)?|[\w-]+\.(?:py|md|json|toml)")
DOTTED = re.compile(r"(?:filters|safe_envs)(?:\.\w+)+")


def cited_paths() -> list[tuple[str, str]]:
    found = []
    for page in PAGES:
        where = str(page.relative_to(ROOT))
        for span in inline_spans(page):
            found += [(where, span)] if PATH.fullmatch(span) else []
        for block in blocks(page):
            if block.language in ("bash", "sh", "shell", "console"):
                for command in split_commands(block.text, where):
                    found += [(where, t) for t in command.argv if PATH.fullmatch(t) and command.cwd == ROOT]
    return [
        (w, p)
        for w, p in found
        if p.split("/")[0].split(":")[0] in REPOSITORY_ROOTS and not p.startswith("docs/_build")
    ]


@pytest.mark.parametrize("where, cited", cited_paths(), ids=lambda v: str(v))
def test_every_cited_repository_path_exists(where: str, cited: str) -> None:
    path, _, line = cited.partition(":")
    if "{" in path:  # a{b,c}d
        head, rest = path.split("{", 1)
        options, tail = rest.split("}", 1)
        paths = [head + option + tail for option in options.split(",")]
    else:
        paths = [path]
    for one in paths:
        matches = list(ROOT.glob(one)) if "*" in one else [ROOT / one]
        assert matches and all(m.exists() for m in matches), f"{where} cites {cited}, which does not exist"
        if line:
            assert len(matches[0].read_text().splitlines()) >= int(line), f"{where}: {cited} has no such line"


def test_every_markdown_link_points_at_a_file() -> None:
    missing = []
    for page in PAGES:
        for target in LINK.findall(prose(page)):
            if re.match(r"[a-z]+:", target) or target.startswith("#"):
                continue
            if not (page.parent / target.split("#")[0]).exists():
                missing.append(f"{page.relative_to(ROOT)} → {target}")
    assert not missing, "links to nothing:\n" + "\n".join(missing)


def resolve(dotted: str) -> object:
    """The object a dotted name names: the longest importable module, then attributes."""
    parts = dotted.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            target = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for attribute in parts[cut:]:
            target = getattr(target, attribute)
        return target
    raise ImportError(dotted)


def cited_names() -> list[tuple[str, str]]:
    found = set()
    for page in PAGES:
        where = str(page.relative_to(ROOT))
        for span in inline_spans(page):
            found |= {(where, m) for m in DOTTED.findall(span) if not re.search(r"\.(py|md)$", m)}
        for block in blocks(page):
            if block.language == "python":
                for module, names in re.findall(
                    r"^from ((?:filters|safe_envs)[\w.]*) import ([\w, ]+)", block.text, re.M
                ):
                    found |= {(where, f"{module}.{name.strip()}") for name in names.split(",")}
    # the docstrings of the envs' pages cite names too
    for scenario in model_cards.SCENARIOS:
        entry = safe_envs.get_scenario(scenario).entry_point
        module, _, name = entry.partition(":")
        doc = getattr(importlib.import_module(module), name).__doc__
        found |= {(f"{name} docstring", m) for m in DOTTED.findall(doc)}
    return sorted(found)


@pytest.mark.parametrize("where, name", cited_names(), ids=lambda v: str(v))
def test_every_cited_dotted_name_exists(where: str, name: str) -> None:
    try:
        resolve(name)
    except (ImportError, AttributeError) as error:
        pytest.fail(f"{where} cites {name}, which does not resolve: {error}")


# ----- python blocks ----------------------------------------------------------------------------
def test_every_python_block_compiles() -> None:
    for block in python_blocks():
        compile(block.text, block.where, "exec")


@pytest.mark.parametrize(
    "block",
    [b for b in python_blocks() if b.page in (README, DOCS / "quickstart.md")],
    ids=lambda b: b.where,
)
def test_the_tour_and_the_quickstart_run(block: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.chdir(tmp_path)  # from an empty folder: the models load by name, nothing lands in the checkout
    with contextlib.redirect_stdout(io.StringIO()) as printed:
        exec(compile(block.text, block.where, "exec"), {"__name__": "__main__"})
    assert printed.getvalue().strip(), f"{block.where} printed nothing"
    assert not list(tmp_path.iterdir())


# ----- the model cards and the README's trust table ------------------------------------------------
@pytest.mark.parametrize("scenario", model_cards.SCENARIOS)
def test_the_readme_trust_table_matches_the_model_file(scenario: str) -> None:
    row = next(line for line in README.read_text().splitlines() if line.startswith(f"| [{scenario}]"))
    figures = model_cards.trust_row(scenario)
    level = figures["level"].replace("-", "−")
    assert f"{level} ({figures['certified']}" in row, f"README's {scenario} row: {row}"
    assert f"ε = {figures['closed_loop_epsilon']}" in row and f"over {figures['closed_loop_horizon']}" in row


@pytest.mark.parametrize("scenario", model_cards.SCENARIOS)
def test_every_model_card_table_renders_from_the_model_file(scenario: str) -> None:
    card = (DOCS / "models" / f"{scenario}.md").read_text()
    meta = model_cards.load_metadata(scenario)
    for which in re.findall(rf"```{{model-card}} {scenario} ([\w-]+)", card):
        text = model_cards.render(scenario, which)
        assert "|---|" in text
    assert model_cards.verify_command(scenario, meta) in model_cards.render(scenario, "rollouts")
    assert f"{meta['certification']['level']:+.4f}".replace("-", "−") in model_cards.render(scenario, "rollouts")
    with pytest.raises(ValueError, match="unknown model-card table"):
        model_cards.render(scenario, "no_such_table")


# ----- the worked example of "adding a scenario" ------------------------------------------------
@pytest.fixture()
def braking_wall() -> Iterator[object]:
    sys.path.insert(0, str(DOCS / "examples"))
    try:
        module = importlib.import_module("braking_wall")
        yield module
    finally:
        sys.path.remove(str(DOCS / "examples"))
        if "braking_wall" in safe_envs.scenario_names():
            safe_envs.unregister_scenario("braking_wall")
        sys.modules.pop("braking_wall", None)


def test_the_worked_example_has_the_closed_form_it_claims(braking_wall) -> None:
    """Full braking from random states, simulated finely: the farthest point matches analytic_value."""
    system = braking_wall.BrakingWall()
    rng = np.random.default_rng(0)
    states = rng.uniform(system.state_low, system.state_high, (200, 2))
    brakes = rng.uniform(system.beta_low, system.beta_high, (200, 1))
    dt, state, lowest = 1e-3, states.copy(), system.target(states, brakes)
    for _ in range(int(round(system.horizon / dt))):
        braking = np.where(state[:, 1:] > 0, -brakes, 0.0)  # brake while moving towards the wall
        state = state + dt * system.dynamics(state, braking, None, brakes)
        lowest = np.minimum(lowest, system.target(state, brakes))
    np.testing.assert_allclose(braking_wall.analytic_value(states, brakes[:, 0]), lowest, atol=2e-3)


def test_the_worked_example_trains_and_runs_under_the_filter(braking_wall, tmp_path: Path) -> None:
    env = gym.make("BrakingWall-v0", render_mode="rgb_array", beta_schedule="random_drift")
    check_env(env.unwrapped, skip_render_check=False)
    config = TrainConfig(scenario="braking_wall", hidden_width=16, hidden_layers=2, steps=30, batch_size=256, threads=1)
    trainer = Trainer(config, tmp_path / "run")
    vf = load_value_function(export_model(trainer, tmp_path / "model", trainer.train(progress=False)))
    np.testing.assert_allclose(  # the exact boundary condition: V(x, 0; β) = l(x)
        vf.value(np.array([[0.2, 0.5]]), [1.0], horizon=0.0), [0.6], atol=1e-5
    )
    env = SafetyFilterWrapper(gym.make("BrakingWall-v0", beta_schedule="random_drift"), vf, mode="adaptive")
    _, info = env.reset(seed=1)
    betas = [info["beta"][0]]
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(np.array([1.5], np.float32))
        assert {"filter_active", "value", "beta_used", "cost", "clearance", "state", "time"} <= set(info)
        assert info["beta_used"][0] == betas[-1]  # adaptive: the β the env had when the action was chosen
        betas.append(info["beta"][0])
        if terminated or truncated:
            break
    assert len(set(np.round(betas, 9))) > 1, "β never moved: the env does not update it after a step"
