"""Sphinx directives of the param-reach docs.

- ``{env-summary} SCENARIO``: a table of what the registered spec and the system say about an env;
  ``{env-docstring} SCENARIO``: the env class's docstring (Gymnasium's headings, in Markdown) as
  the page's sections.
- ``{model-card} SCENARIO TABLE``: one table of a model card, read from the shipped model's
  ``model.json`` (:mod:`model_cards`), with the command that reproduces it.

Both parse Markdown through MyST (``nested_parse`` of a directive in a MyST page is Markdown).
"""

from __future__ import annotations

import importlib
import inspect
import re

import model_cards
from docutils import nodes
from docutils.statemachine import StringList
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective

#: reST roles in docstrings → MyST roles
_ROLE = re.compile(r":(class|func|mod|meth|attr|data|obj|exc):`([^`]+)`")
#: an "optimal" star right after a symbol, u*(∇V): a literal star, not emphasis
_STAR = re.compile(r"(?<=[A-Za-z])\*(?=\()")
#: a lone reST star that opens no emphasis, as in "(N, *shape)": escaped so that docutils keeps it literal
_LONE_STAR = re.compile(r"(?<=[\s(\[])\*(?=\w[^*]*$)")


def docstring_markdown(text: str) -> str:
    """A Gymnasium-style docstring (Markdown with reST roles) as MyST Markdown."""
    return _STAR.sub(r"\\*", _ROLE.sub(r"{py:\1}`\2`", text))


def escape_lone_stars(app: Sphinx, what: str, name: str, obj: object, options: object, lines: list[str]) -> None:
    """autodoc hook: a star that opens no emphasis on its line is a literal star."""
    lines[:] = [_LONE_STAR.sub(r"\\*", line) for line in lines]


def env_summary(scenario: str) -> str:
    """A table of what the registry and the system say about a scenario's env."""
    import gymnasium as gym

    import safe_envs

    spec = safe_envs.get_scenario(scenario)
    system = spec.make_system()
    entry = spec.entry_point if isinstance(spec.entry_point, str) else spec.entry_point.__qualname__
    params = zip(system.beta_names, system.beta_bounds, strict=True)
    settings = ", ".join(f"`{k}={v!r}`" for k, v in spec.eval_env_kwargs.items())
    rows = [
        ["id", f"`{spec.env_id}`"],
        ["make", f'`gym.make("{spec.env_id}")` after `import safe_envs`'],
        *[
            [f"`{env_id}`", "its defaults: " + ", ".join(f"`{k}={v!r}`" for k, v in kwargs.items())]
            for env_id, kwargs in spec.env_versions.items()
        ],
        ["env class", f"`{entry.replace(':', '.')}`"],
        ["native vector env", f"`{spec.vector_entry_point.replace(':', '.')}`" if spec.vector_entry_point else "–"],
        ["system", f"`{type(system).__module__}.{type(system).__name__}` ({system.problem} problem)"],
        ["β", ", ".join(f"`{name}` ∈ [{lo:g}, {hi:g}]" for name, (lo, hi) in params)],
        ["value function's horizon T", f"{system.horizon:g} s"],
        ["shipped model", f"[{scenario}](../models/{scenario}.md)"],
        ["failure / success flags", f'`info["{spec.failure_key}"]` / `info["{spec.success_key}"]`'],
        ["evaluation settings", settings or "the env's defaults"],
    ]
    gym.spec(spec.env_id)  # the id must be registered
    return model_cards.table(["", ""], rows)


class MarkdownDirective(SphinxDirective):
    """A directive whose output is Markdown parsed in place (headings become sections)."""

    def markdown(self) -> str:
        raise NotImplementedError

    def run(self) -> list[nodes.Node]:
        container = nodes.section()
        container.document = self.state.document
        lines = StringList(self.markdown().splitlines(), source=self.get_source_info()[0])
        self.state.nested_parse(lines, self.content_offset, container, match_titles=True)
        return container.children


class EnvSummary(MarkdownDirective):
    """``{env-summary} SCENARIO``: the table of what the registry and the system say."""

    required_arguments = 1

    def markdown(self) -> str:
        return env_summary(self.arguments[0])


class EnvDocstring(MarkdownDirective):
    """``{env-docstring} SCENARIO``: the env class's docstring, its headings as the page's sections."""

    required_arguments = 1

    def markdown(self) -> str:
        import safe_envs

        entry = safe_envs.get_scenario(self.arguments[0]).entry_point
        if isinstance(entry, str):
            module, _, name = entry.partition(":")
            entry = getattr(importlib.import_module(module), name)
        self.env.note_dependency(inspect.getsourcefile(entry))
        return docstring_markdown(inspect.getdoc(entry))


class ModelCard(MarkdownDirective):
    required_arguments = 2

    def markdown(self) -> str:
        scenario, which = self.arguments
        self.env.note_dependency(str(model_cards.shipped_models_dir() / scenario / "model.json"))
        return model_cards.render(scenario, which)


def setup(app: Sphinx) -> dict[str, object]:
    app.add_directive("env-summary", EnvSummary)
    app.add_directive("env-docstring", EnvDocstring)
    app.add_directive("model-card", ModelCard)
    app.connect("autodoc-process-docstring", escape_lone_stars)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
