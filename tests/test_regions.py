"""Named input regions of a certificate: the model's box and the starts an env draws."""

import gymnasium as gym
import numpy as np
import pytest

from filters.assurance.regions import box_region, env_start_region, named_region, start_seeds
from filters.assurance.sampling import sample_accepted, sample_domain


def test_the_box_region_draws_what_the_box_certificate_always_drew(vf):
    """The whole-box certificate's samples are unchanged: the box region makes the same draws."""
    expected = sample_domain(vf, 500, np.random.default_rng(3))
    drawn = box_region(vf).sample(500, np.random.default_rng(3))
    for got, want in zip(drawn, expected, strict=True):
        np.testing.assert_array_equal(got, want)


def test_env_starts_are_the_single_envs_own_resets(vf):
    """Start i of the region is the model state and β of the single env reset with seed i."""
    region = env_start_region("air3d", vf)
    states, params = region.sample(6, np.random.default_rng(11))
    seeds = start_seeds(6, np.random.default_rng(11))
    env = gym.make("ParamAir3D-v0").unwrapped
    for row, seed in enumerate(seeds):
        env.reset(seed=seed)
        np.testing.assert_array_equal(states[row], env.safety_state())
        np.testing.assert_array_equal(params[row], np.atleast_1d(env.beta))
    assert len({tuple(row) for row in states}) == 6, "six seeds, six different starts"


def test_accepted_samples_of_a_region_lie_in_it_and_pass_the_level(vf):
    """Rejection from a region keeps only its own states (an Air3D start puts the pursuer within
    the env's start radii), and only those the model accepts."""
    region = env_start_region("air3d", vf)
    states, params = sample_accepted(vf, 40, 0.05, np.random.default_rng(0), region=region)
    assert np.all(vf.value(states, params) > 0.05)
    r_low, r_high = gym.make("ParamAir3D-v0").unwrapped.start_radii
    distance = np.linalg.norm(states[:, :2], axis=1)
    assert np.all((distance >= r_low - 1e-12) & (distance <= r_high + 1e-12))


def test_a_region_certificate_is_stored_with_its_region_beside_the_box_one(tmp_path, capsys):
    """``verify --certify --region env_starts --write`` certifies the env's starts: the entry
    names its region, its accepted share is of those starts, and the box certificate stays."""
    import json
    import shutil
    from pathlib import Path

    from filters import load_value_function
    from filters.assurance.verify import main

    target = tmp_path / "air3d"
    shutil.copytree(Path(load_value_function("air3d").directory), target)
    box = json.loads((target / "model.json").read_text())["certification"]
    arguments = ["air3d", "--model", str(target), "--certify", "--region", "env_starts", "--write"]
    main(
        [
            *arguments,
            "--calibration-samples",
            "100",
            "--epsilon",
            "0.05",
            "--failure-probability",
            "0.01",
            "--dt",
            "0.05",
        ]
    )
    out = capsys.readouterr().out
    assert "certifying over the region 'env_starts': the starts ParamAir3D-v0 draws at reset" in out
    metadata = json.loads((target / "model.json").read_text())
    entry = metadata["region_certifications"]["env_starts"]
    assert entry["region"] == env_start_region("air3d", load_value_function(target)).record()
    assert entry["samples"] == 90  # ln(0.01) / ln(0.95), rounded up, at k = 0
    assert 0.0 <= entry["certified_safe_fraction"] <= 1.0
    assert metadata["certification"] == box, "the box certificate is left as it was"


def test_region_is_an_option_of_certify(capsys):
    from filters.assurance.verify import main

    with pytest.raises(SystemExit):
        main(["air3d", "--region", "env_starts"])
    assert "--region names the region of a --certify run" in capsys.readouterr().err


def test_an_unknown_region_is_refused_by_name(vf):
    with pytest.raises(ValueError, match="unknown region 'starts'.*box, env_starts"):
        named_region("starts", vf)


def test_a_region_certificate_without_a_finite_level_is_refused_on_load(tmp_path):
    """A stored region certificate is read as a certified level: a model file whose entry has
    none is refused, naming the entry."""
    import json
    import shutil
    from pathlib import Path

    from filters import load_value_function

    source = Path(load_value_function("air3d").directory)
    target = tmp_path / "air3d"
    shutil.copytree(source, target)
    metadata = json.loads((target / "model.json").read_text())
    metadata["region_certifications"] = {"env_starts": {"level": float("nan")}}
    (target / "model.json").write_text(json.dumps(metadata))
    with pytest.raises(ValueError, match=r"region_certifications\.env_starts\.level must be a finite number"):
        load_value_function(target)
    metadata["region_certifications"] = {"env_starts": {"level": 0.0, "region": {"name": "env_starts"}}}
    (target / "model.json").write_text(json.dumps(metadata))
    assert load_value_function(target).metadata["region_certifications"]["env_starts"]["level"] == 0.0


def test_a_plugin_without_a_vector_env_draws_its_starts_from_its_single_env(gusty_cart):
    """The gusty cart example (a plugin file, no native vector env): start i is its env's reset
    with seed i, read through the single env."""
    import safe_envs
    from filters import load_value_function

    spec = safe_envs.get_scenario("gusty_cart")
    assert spec.vector_entry_point is None
    vf = load_value_function("air3d")  # only its system's sizes are read when no vector env is made
    region = env_start_region("gusty_cart", vf)
    states, params = region.sample(4, np.random.default_rng(5))
    env = gym.make(spec.env_id).unwrapped
    for row, seed in enumerate(start_seeds(4, np.random.default_rng(5))):
        env.reset(seed=seed)
        np.testing.assert_array_equal(states[row], env.safety_state())
        np.testing.assert_array_equal(params[row], np.atleast_1d(env.beta))
    assert region.record()["description"] == "the starts GustyCart-v0 draws at reset"
