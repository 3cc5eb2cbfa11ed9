"""Where the released models are, for a source checkout and an installed wheel alike.

The repository keeps them in ``trained_models/<scenario>/`` at its root; a wheel carries the same
folders as package data in ``filters/trained_models/<scenario>/`` (see ``setup.py``). Every
lookup of a model by scenario name goes through :func:`shipped_models_dir`.
"""

from __future__ import annotations

from pathlib import Path

#: the folder name, both at the repository root and inside the installed ``filters`` package
MODELS_FOLDER = "trained_models"


def shipped_models_dir() -> Path:
    """The folder that holds one model folder per shipped scenario.

    Inside an installed wheel that is ``filters/trained_models``; in a checkout (run in place or
    installed editable) the package has no such folder and the models are the root's ``trained_models/``.
    """
    package_root = Path(__file__).resolve().parents[1]
    packaged = package_root / MODELS_FOLDER
    return packaged if packaged.is_dir() else package_root.parent / MODELS_FOLDER
