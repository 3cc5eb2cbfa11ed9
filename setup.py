"""Package layout: the packages, and the shipped models as package data.

``pyproject.toml`` holds the project's metadata; this file holds what it cannot say: that the
repository's ``trained_models/<scenario>/`` folders go into the wheel as the package data
``filters/trained_models/<scenario>/`` (found there by ``filters.model.shipped_models``), while
``trained_models/candidates/`` (experimental runs and their checkpoints) is not shipped.
"""

from setuptools import find_packages, setup

SHIPPED_MODELS = ("air3d", "human_robot", "rocket_landing", "three_vehicle")
# grid_slices.npz, proved_cells.npz: air3d only; terminal/: a time-marched model's terminal model (three_vehicle)
MODEL_FILES = (
    "model.json",
    "model.safetensors",
    "grid_slices.npz",
    "proved_cells.npz",
    "terminal/model.json",
    "terminal/model.safetensors",
)
MODELS_PACKAGE = "filters.trained_models"

setup(
    packages=[*find_packages(include=["safe_envs*", "filters*"]), MODELS_PACKAGE],
    package_dir={MODELS_PACKAGE: "trained_models"},
    package_data={MODELS_PACKAGE: [f"{model}/{file}" for model in SHIPPED_MODELS for file in MODEL_FILES]},
    exclude_package_data={MODELS_PACKAGE: ["candidates/*"]},
)
