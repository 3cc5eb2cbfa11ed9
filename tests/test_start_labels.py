"""Episode starts labelled safe by the model's certificate over the env's own starts."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.evaluate import evaluate
from filters.assurance.regions import env_starts_of_seeds
from filters.assurance.start_labels import covering_start_certificate, region_certified_starts

torch.set_num_threads(1)

SEEDS = list(range(4000, 4030))
#: a box level stricter than the shipped model's, above which about half of these starts' V lie
STRICT_BOX_LEVEL = -0.3


@pytest.fixture(scope="module")
def rocket():
    return load_value_function("rocket_landing")


def model_copy(tmp_path: Path, change) -> Path:
    """The shipped rocket model in ``tmp_path`` with its JSON changed by ``change(metadata)``."""
    target = tmp_path / "rocket"
    shutil.copytree(Path(load_value_function("rocket_landing").directory), target)
    path = target / "model.json"
    metadata = json.loads(path.read_text())
    change(metadata)
    path.write_text(json.dumps(metadata))
    return target


def test_a_start_is_region_certified_where_v_at_the_deadline_lies_below_the_regions_level(rocket):
    """The label is V(start, T; β) against the stored env-starts level, by the reach convention."""
    level = rocket.metadata["region_certifications"]["env_starts"]["level"]
    certified = region_certified_starts(rocket, "rocket_landing", SEEDS)
    states, params = env_starts_of_seeds("rocket_landing", rocket, SEEDS)
    values = rocket.with_options(clamp_beta=True, outside_states="extrapolate").value(states, params)
    np.testing.assert_array_equal(certified, values < level)
    assert certified.mean() > 0.5, "the shipped certificate covers most of the env's starts"


def test_the_evaluation_labels_a_start_safe_by_either_certificate(tmp_path):
    """Default labels = the box certificate's labels (a model without the region certificate) or
    the region's; an explicit threshold keeps the convention's labels alone. The box level is set
    stricter than the shipped one here, where half of these starts lie above it, so that the region
    adds starts."""

    def stricter_box(metadata):
        metadata["certification"]["level"] = STRICT_BOX_LEVEL
        metadata.pop("closed_loop_certification", None)

    episodes = len(SEEDS)
    rocket = load_value_function(model_copy(tmp_path / "both", stricter_box))
    _, both = evaluate("rocket_landing", episodes, rocket, seed=SEEDS[0], modes=("none",), progress=False)

    def box_alone(metadata):
        stricter_box(metadata)
        metadata.pop("region_certifications")

    box_only = load_value_function(model_copy(tmp_path / "box", box_alone))
    assert region_certified_starts(box_only, "rocket_landing", SEEDS) is None
    _, boxed = evaluate("rocket_landing", episodes, box_only, seed=SEEDS[0], modes=("none",), progress=False)
    region = region_certified_starts(rocket, "rocket_landing", SEEDS)
    box = np.array([result.started_safe for result in boxed])
    assert 0 < box.sum() < episodes, "the stricter box level must split these starts"
    np.testing.assert_array_equal([result.started_safe for result in both], box | region)
    assert (box | region).sum() > box.sum(), "the region certificate must add starts here"
    margin = -rocket.certified_level
    _, explicit = evaluate(
        "rocket_landing", episodes, rocket, seed=SEEDS[0], threshold=margin, modes=("none",), progress=False
    )
    np.testing.assert_array_equal([result.started_safe for result in explicit], box)


def test_settings_that_draw_the_same_starts_stay_covered_and_others_do_not(rocket, tmp_path):
    """An episode length or a step leaves the resets alone; a pad schedule that starts elsewhere,
    another env's region or a shorter deadline than the certificate's horizon is not covered."""
    assert covering_start_certificate(rocket, "rocket_landing", {"dt": 0.02}) is not None
    assert covering_start_certificate(rocket, "rocket_landing", {"beta_schedule": "drift"}) is None
    assert region_certified_starts(rocket, "rocket_landing", SEEDS, {"landing_deadline": 0.5}) is None

    def other_env(metadata):
        metadata["region_certifications"]["env_starts"]["region"]["description"] = "the starts ParamAir3D-v0 draws"

    assert covering_start_certificate(load_value_function(model_copy(tmp_path, other_env)), "rocket_landing") is None


def test_a_region_drawn_with_settings_covers_those_settings(tmp_path):
    """The stored env settings of the region decide: drawn under the drifting pad, it covers the
    drifting-pad evaluation and not the default one (whose pads start elsewhere)."""

    def drawn_drifting(metadata):
        metadata["region_certifications"]["env_starts"]["region"]["env_kwargs"] = {"beta_schedule": "drift"}

    drifting = load_value_function(model_copy(tmp_path, drawn_drifting))
    assert covering_start_certificate(drifting, "rocket_landing", {"beta_schedule": "drift"}) is not None
    assert covering_start_certificate(drifting, "rocket_landing") is None
