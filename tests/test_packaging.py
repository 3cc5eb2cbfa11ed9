"""The sdist and the wheel carry the shipped models, and only those.

The sdist is built from the checkout and the wheel from the unpacked sdist, each by calling the
build backend (setuptools, offline, no build isolation), as a package index's users would get them.
Installing the wheel into a fresh environment and loading the models by name is left to ``.ci/run``.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

from filters.model.shipped_models import MODELS_FOLDER, shipped_models_dir
from filters.model.value_function import MODELS_DIR

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_MODELS = ("air3d", "human_robot", "rocket_landing", "three_vehicle")
MODEL_FILES = {name: {"model.json", "model.safetensors"} for name in SHIPPED_MODELS}
MODEL_FILES["air3d"] |= {"grid_slices.npz", "proved_cells.npz"}  # its grid truth's slices; its proof (issue #49)
MODEL_FILES["three_vehicle"] |= {"terminal/model.json", "terminal/model.safetensors"}  # its time-marching's 1 s model
MODEL_FILES["rocket_landing"] |= {"terminal/model.json", "terminal/model.safetensors"}  # its 0.5 s model


def is_run_output(name: str) -> bool:
    """A candidate model, a training checkpoint or a loss log: nothing a user of the package needs."""
    path = Path(name)
    return "candidates" in path.parts or path.suffix in {".pt", ".ckpt"} or path.name == "losses.csv"


def build(hook: str, source: Path, out_dir: Path) -> Path:
    """Run the build backend's ``hook`` (build_sdist or build_wheel) in ``source``; the artefact's path."""
    code = f"import sys; from setuptools import build_meta; print(build_meta.{hook}(sys.argv[1]))"
    result = subprocess.run(
        [sys.executable, "-c", code, str(out_dir)], cwd=source, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr[-4000:]
    return out_dir / result.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[str], list[str]]:
    """The member names of the sdist (without its top folder) and of the wheel built from it."""
    out = tmp_path_factory.mktemp("dist")
    sdist = build("build_sdist", ROOT, out)
    with tarfile.open(sdist) as archive:
        archive.extractall(out / "unpacked", filter="data")
        sdist_names = [m.name.split("/", 1)[1] for m in archive.getmembers() if m.isfile() and "/" in m.name]
    (top,) = (out / "unpacked").iterdir()
    wheel = build("build_wheel", top, out)
    with zipfile.ZipFile(wheel) as archive:
        wheel_names = archive.namelist()
    return sdist_names, wheel_names


def model_files(names: list[str], folder: str) -> dict[str, set[str]]:
    """{model name: its files' paths inside its folder} for the members ``folder/<model>/...``."""
    found: dict[str, set[str]] = {}
    for name in names:
        if name.startswith(folder + "/") and name.count("/") >= folder.count("/") + 2 and not name.endswith("/"):
            model, file = name.removeprefix(folder + "/").split("/", 1)
            found.setdefault(model, set()).add(file)
    return found


def test_the_wheel_carries_the_four_models_as_package_data(artefacts: tuple[list[str], list[str]]) -> None:
    _, wheel = artefacts
    assert model_files(wheel, f"filters/{MODELS_FOLDER}") == MODEL_FILES


def test_the_sdist_carries_the_four_models_where_the_checkout_keeps_them(
    artefacts: tuple[list[str], list[str]],
) -> None:
    sdist, _ = artefacts
    assert model_files(sdist, MODELS_FOLDER) == MODEL_FILES
    assert {"setup.py", "pyproject.toml"} <= set(sdist)


@pytest.mark.parametrize("which", ["sdist", "wheel"])
def test_no_candidate_run_or_checkpoint_is_shipped(artefacts: tuple[list[str], list[str]], which: str) -> None:
    names = artefacts[0] if which == "sdist" else artefacts[1]
    leaked = [name for name in names if is_run_output(name)]
    assert not leaked


def test_every_model_folder_of_the_checkout_but_the_candidates_is_shipped() -> None:
    folders = {path.name for path in (ROOT / MODELS_FOLDER).iterdir() if path.is_dir()}
    assert folders - {"candidates"} == set(SHIPPED_MODELS)
    for name in SHIPPED_MODELS:
        folder = ROOT / MODELS_FOLDER / name
        files = {path.relative_to(folder).as_posix() for path in folder.rglob("*") if path.is_file()}
        assert files == MODEL_FILES[name]


def test_in_the_checkout_models_are_found_at_the_root() -> None:
    assert shipped_models_dir() == MODELS_DIR == ROOT / MODELS_FOLDER


def test_an_installed_package_finds_its_own_copy_first(tmp_path: Path) -> None:
    """Laid out as in site-packages, the lookup takes ``filters/trained_models`` over a root folder."""
    tmp_path = tmp_path.resolve()
    model_package = tmp_path / "filters" / "model"
    model_package.mkdir(parents=True)
    shutil.copy(ROOT / "filters" / "model" / "shipped_models.py", model_package)
    (tmp_path / MODELS_FOLDER).mkdir()
    spec = importlib.util.spec_from_file_location("installed_shipped_models", model_package / "shipped_models.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.shipped_models_dir() == tmp_path / MODELS_FOLDER
    (tmp_path / "filters" / MODELS_FOLDER).mkdir()
    assert module.shipped_models_dir() == tmp_path / "filters" / MODELS_FOLDER
