"""Rollout validation and the scenario-optimisation certificate."""

import math

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.certificates import _certify, calibrated_level, certify
from filters.assurance.model_rollouts import rollout_min_target
from filters.assurance.statistics import binomial_tail_epsilon, samples_needed

torch.set_num_threads(1)


def test_sample_count_and_epsilon_of_the_binomial_bound():
    n = samples_needed(1e-3, 1e-10)
    assert n == math.ceil(math.log(1e-10) / math.log(1 - 1e-3))  # (1 − ε)^N ≤ β for k = 0
    assert binomial_tail_epsilon(n, 0, 1e-10) == pytest.approx(1e-3, rel=1e-3)
    # tolerating outliers needs more samples for the same guarantee, and they satisfy the bound
    from scipy.stats import binom

    tolerant = samples_needed(1e-3, 1e-10, violations=5)
    assert tolerant > n and binom.cdf(5, tolerant, 1e-3) <= 1e-10
    assert binomial_tail_epsilon(n, 5, 1e-10) > 1e-3


def test_rollouts_follow_the_true_dynamics():
    vf = load_value_function("air3d")
    # head-on at 1.5 m/s closing speed from 0.4 m: no escape in time for the slow evader
    head_on = np.array([[0.4, 0.0, np.pi]])
    assert rollout_min_target(vf, head_on, np.array([[-1.5]]))[0] <= 0
    # pursuer behind, same heading and speed: the distance never shrinks below the start
    behind = np.array([[-0.8, 0.0, 0.0]])
    assert rollout_min_target(vf, behind, np.array([[1.5]]))[0] == pytest.approx(0.55, abs=0.02)


def test_certificate_of_the_shipped_model():
    """Small-budget certificate: no violation among the fresh samples above the level found."""
    vf = load_value_function("air3d")
    certificate = certify(vf, epsilon=0.02, confidence=1e-3, calibration_samples=4000, seed=1)
    assert certificate.violations == 0
    assert certificate.samples == samples_needed(0.02, 1e-3)
    assert certificate.level >= 0.0
    assert certificate.certified_safe_fraction <= certificate.learned_safe_fraction
    assert certificate.epsilon == pytest.approx(0.02, rel=0.01)


def test_with_no_outliers_allowed_the_level_lies_at_the_worst_contradiction():
    values = np.array([-0.3, 0.05, 0.2, 0.4, 0.7])
    assert calibrated_level(values, np.array([1, 1, 1, 0, 0], bool), 0, 23_015) == 0.2
    assert calibrated_level(values, np.array([1, 0, 0, 0, 0], bool), 0, 23_015) == 0.0  # only below 0
    assert calibrated_level(values, np.zeros(5, bool), 0, 23_015) == 0.0


def test_with_outliers_allowed_the_level_is_the_lowest_whose_expected_count_fits():
    from filters.assurance.statistics import wilson_interval

    rng = np.random.default_rng(3)
    values = rng.uniform(-1, 1, 200_000)
    # contradictions: 2 % of the states below 0.1, 1 in 10,000 up to 0.8, one outlier at 0.9
    contradicted = np.where(values < 0.1, rng.random(values.size) < 0.02, rng.random(values.size) < 1e-4)
    contradicted &= values < 0.8
    contradicted[np.argmin(np.abs(values - 0.9))] = True
    fresh = samples_needed(1e-3, 1e-10, 100)
    level = calibrated_level(values, contradicted, 100, fresh)
    assert calibrated_level(values, contradicted, 0, fresh) == pytest.approx(0.9, abs=1e-3)  # the outlier
    assert 0.05 < level < 0.1  # in the dense band's edge, far below the outlier

    def fits(at):
        accepted = values > at
        expected = fresh * wilson_interval(int(np.sum(contradicted & accepted)), int(accepted.sum()))[1]
        return expected + 2 * np.sqrt(expected) <= 100

    assert fits(level)
    below = np.sort(values[contradicted & (values < level) & (values > 0)])
    assert not any(fits(v) for v in below[-20:])  # no lower contradiction's level would do
    # more outliers allowed never asks for a stricter level
    assert calibrated_level(values, contradicted, 200, samples_needed(1e-3, 1e-10, 200)) <= level


def test_the_level_rule_refuses_mismatched_inputs():
    with pytest.raises(ValueError, match="matching 1-D"):
        calibrated_level(np.zeros(3), np.zeros(4, bool), 1, 100)
    with pytest.raises(ValueError, match="non-negative"):
        calibrated_level(np.zeros(3), np.zeros(3, bool), -1, 100)


class _KnownRateRollouts:
    """Rollouts stand-in: contradicts a state with probability 0.05 where V < 0.3, 2 · 10⁻⁴ up to
    V = 0.6 and never above."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def outcomes(self, vf, states, params, dt):
        values = vf.value(states, params)
        rate = np.where(values < 0.3, 0.05, np.where(values < 0.6, 2e-4, 0.0))
        return np.where(self.rng.random(len(states)) < rate, -1.0, 1.0)


def test_an_outlier_tolerant_certificate_holds_its_epsilon_at_a_lower_level():
    """Against outcomes whose true contradiction rate is known, k = 100 certifies ε = 10⁻³ at a
    level where that rate (2 · 10⁻⁴) lies below ε, while k = 0 must climb past every outlier."""
    vf = load_value_function("air3d")
    tolerant = _certify(vf, 1e-3, 1e-10, 100, 60_000, 0, 0.005, None, _KnownRateRollouts(1))
    strict = _certify(vf, 1e-3, 1e-10, 0, 60_000, 0, 0.005, None, _KnownRateRollouts(1))
    assert tolerant.violations <= 100 and tolerant.samples == samples_needed(1e-3, 1e-10, 100)
    assert tolerant.epsilon <= 1e-3 + 1e-9
    assert 0.25 < tolerant.level < 0.35 < strict.level  # past the dense band only
    assert tolerant.certified_safe_fraction > strict.certified_safe_fraction


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
def test_stored_certificate_holds_on_fresh_rollouts(scenario):
    """Every shipped model carries its certificate, and fresh samples of the certified set agree."""
    from filters.assurance.model_rollouts import accepted_but_contradicted
    from filters.assurance.sampling import sample_accepted

    vf = load_value_function(scenario)
    certificate = vf.metadata["certification"]
    assert vf.certified_level == certificate["level"]
    assert certificate["epsilon"] <= 1e-3 + 1e-9 and certificate["confidence"] >= 1 - 1e-10
    assert certificate["samples"] >= samples_needed(1e-3, 1e-10, certificate["violations"])
    assert certificate["certified_safe_fraction"] <= certificate["learned_safe_fraction"]
    sign = 1.0 if vf.problem == "avoid" else -1.0
    states, params = sample_accepted(vf, 1500, sign * vf.certified_level, np.random.default_rng(7))
    outcome = rollout_min_target(vf, states, params)
    bad = accepted_but_contradicted(vf, vf.value(states, params), outcome, vf.certified_level)
    # ε = 10⁻³ makes 1.5 violations the expectation at worst; 1 % would mean a broken certificate
    assert bad.mean() <= 0.01


def test_a_closed_loop_certificate_names_its_adversary_and_holds_for_air3d():
    from filters.assurance.certificates import certify_closed_loop

    vf = load_value_function("air3d")
    assert "d*" in vf.metadata["certification"]["adversary"]
    closed = certify_closed_loop(vf, epsilon=0.25, confidence=0.1, samples=4, rounds=2, segments=4)
    assert "falsifier" in closed["adversary"] and closed["samples"] == samples_needed(0.25, 0.1)
    assert closed["violations"] == 0 and 0.15 < closed["epsilon"] <= 0.25


def test_the_rockets_closed_loop_certificate_faces_a_pad_schedule_of_certified_moves():
    """No disturbance: the adversary is the pad's schedule, restricted to moves the filter can answer;
    the certificate says so, and a miss (final min l > 0) would be a violation."""
    from filters.assurance.certificates import certify_closed_loop

    vf = load_value_function("rocket_landing")
    closed = certify_closed_loop(vf, epsilon=0.25, confidence=0.1, samples=4, rounds=2, segments=4)
    assert "β schedules of certified moves" in closed["adversary"]
    assert closed["violations"] == 0 and closed["worst_outcome"] <= 0


def test_sampling_a_vanishing_accepted_set_fails_with_a_reason(monkeypatch):
    """A level beyond almost all of the model's values must not loop for ever."""
    import filters.assurance.sampling as sampling

    vf = load_value_function("air3d")
    monkeypatch.setattr(sampling, "MAX_REJECTION_DRAWS", 50_000)
    with pytest.raises(RuntimeError, match="of the box"):
        sampling.sample_accepted(vf, 1000, 50.0, np.random.default_rng(0))  # V never exceeds 50


def test_a_stricter_closed_loop_level_becomes_the_filters_default_threshold():
    """A closed-loop certificate at a level above δ (one that held over longer episodes) raises the
    filter's default threshold; one at δ or below it changes nothing."""
    from filters.guard.convention import default_threshold

    vf = load_value_function("air3d")
    delta = vf.certified_level
    vf.metadata["closed_loop_certification"] = {"level": delta + 0.05}
    assert default_threshold(vf) == pytest.approx(delta + 0.05)
    vf.metadata["closed_loop_certification"] = {"level": delta - 0.01}
    assert default_threshold(vf) == pytest.approx(delta)
    reach = load_value_function("rocket_landing")  # reach: the margin is −V, a stricter level is more negative
    reach.metadata["closed_loop_certification"] = {"level": reach.certified_level - 0.1}
    assert default_threshold(reach) == pytest.approx(-(reach.certified_level - 0.1))


def test_a_closed_loop_certificate_at_a_stricter_level_and_a_longer_horizon():
    from filters.assurance.certificates import certify_closed_loop

    vf = load_value_function("air3d")
    closed = certify_closed_loop(
        vf, epsilon=0.25, confidence=0.1, samples=4, rounds=1, segments=4, horizon_s=1.5, level=0.1
    )
    assert closed["level"] == 0.1 and closed["horizon_s"] == 1.5 and closed["violations"] == 0
    assert closed["samples"] == samples_needed(0.25, 0.1) and closed["allowed_violations"] == 0
    with pytest.raises(ValueError, match="no laxer than the certified level"):
        certify_closed_loop(vf, epsilon=0.25, confidence=0.1, level=vf.certified_level - 0.01)


def test_a_closed_loop_certificate_that_allows_violations_draws_the_starts_they_need():
    from filters.assurance.certificates import certify_closed_loop

    vf = load_value_function("air3d")
    closed = certify_closed_loop(
        vf, epsilon=0.25, confidence=0.1, samples=4, rounds=1, segments=4, allowed_violations=2
    )
    assert closed["samples"] == samples_needed(0.25, 0.1, 2) > samples_needed(0.25, 0.1)
    assert closed["allowed_violations"] == 2
    assert closed["epsilon"] == pytest.approx(binomial_tail_epsilon(closed["samples"], closed["violations"], 0.1))
    with pytest.raises(ValueError, match="non-negative"):
        certify_closed_loop(vf, epsilon=0.25, confidence=0.1, allowed_violations=-1)


def test_a_new_model_certificate_retires_a_closed_loop_one_made_at_the_old_level(tmp_path):
    """`verify --certify --write` moves δ; a closed-loop certificate made at the old δ then speaks
    about a set no filter uses and is dropped, while one made at its own stricter level stays."""
    import json
    import shutil

    from filters.assurance.certificates import model_adversary, stale_closed_loop
    from filters.model.file_format import update_metadata

    at_delta = {"certification": {"level": 0.016}, "closed_loop_certification": {"level": 0.016}}
    assert stale_closed_loop(at_delta, new_level=0.020)
    assert not stale_closed_loop(at_delta, new_level=0.016)
    stricter = {"certification": {"level": 0.016}, "closed_loop_certification": {"level": 0.2}}
    assert not stale_closed_loop(stricter, new_level=0.020)
    assert not stale_closed_loop({"certification": {"level": 0.016}}, new_level=0.020)
    model = tmp_path / "model"
    shutil.copytree(load_value_function("air3d").directory, model)
    update_metadata(model, remove=("closed_loop_certification",), note="kept")
    stored = json.loads((model / "model.json").read_text())
    assert "closed_loop_certification" not in stored and stored["note"] == "kept" and "certification" in stored
    from safe_envs import get_system

    assert "d*" in model_adversary(get_system("air3d"))
    assert "no disturbance" in model_adversary(get_system("rocket_landing"))


def test_two_writers_of_a_models_validation_keep_each_others_sections(tmp_path):
    """The grid benchmark and verify each add a section of "validation"; run side by side, the one
    that finished last used to write back the whole entry as it had read it, dropping the other's."""
    import json
    import shutil

    from filters.model.file_format import update_metadata

    model = tmp_path / "model"
    shutil.copytree(load_value_function("air3d").directory, model)
    update_metadata(model, merge=("validation",), validation={"grid": {"rows": []}})
    update_metadata(model, merge=("validation",), validation={"rollouts": {"false_safe_rate": 0.0}})
    validation = json.loads((model / "model.json").read_text())["validation"]
    assert validation["grid"] == {"rows": []} and validation["rollouts"] == {"false_safe_rate": 0.0}
    assert "residual" in validation
    with pytest.raises(ValueError, match="'note', which is not a dict"):
        update_metadata(model, merge=("note",), note="text")


PLUGIN = """
from dataclasses import dataclass

import safe_envs
from safe_envs.envs.air3d import air3d_task_policy
from safe_envs.systems.air3d import Air3D


@dataclass(eq=False)
class Air3DCopy(Air3D):
    name = "air3d_copy"


safe_envs.register_scenario(
    safe_envs.ScenarioSpec(
        name="air3d_copy",
        system=Air3DCopy,
        env_id="ParamAir3DCopy-v0",
        entry_point="safe_envs.envs.air3d:ParamAir3DEnv",
        task_policy=air3d_task_policy,
    )
)
"""


def test_verifying_a_plugins_scenario_without_a_model_says_to_pass_one(tmp_path):
    """A plugin's scenario ships no model: the command says so, instead of a missing file under trained_models/."""
    import os
    import subprocess
    import sys

    (tmp_path / "copy_plugin.py").write_text(PLUGIN)
    command = [sys.executable, "-m", "filters.assurance.verify", "air3d_copy", "--plugin", "copy_plugin"]
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    assert "'air3d_copy' has no shipped model" in done.stderr and "pass --model FOLDER" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("flag", ["--failure-probability", "--confidence"])
def test_the_certificates_failure_probability_keeps_confidence_as_its_former_name(monkeypatch, capsys, flag):
    """β reaches the certificate under its name and under the old one; a bad β is refused by its name."""
    from filters.assurance import verify

    received = {}

    def fake_certificate(vf, epsilon, failure_probability, **options):
        received.update(epsilon=epsilon, failure_probability=failure_probability)
        return {"violations": 0, "samples": 10, "level": 0.0, "horizon_s": 1.0, "epsilon": 0.2, "seconds": 0.0}

    monkeypatch.setattr(verify, "certify_closed_loop", fake_certificate)
    verify.main(["air3d", "--adversary", "falsifier", "--epsilon", "0.2", flag, "1e-3"])
    assert received == {"epsilon": 0.2, "failure_probability": 1e-3}
    assert "confidence 1 − 0.001" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        verify.main(["air3d", flag, "1.5"])
    assert "--failure-probability must lie in (0, 1)" in capsys.readouterr().err


def test_cluster_options_need_the_ray_backend(capsys):
    from filters.assurance import verify

    for argv in (["air3d", "--address", "auto"], ["air3d", "--workers", "2"]):
        with pytest.raises(SystemExit):
            verify.main(argv)
        assert "--address and --workers are options of --backend ray" in capsys.readouterr().err


def test_the_closed_loop_certificate_covers_the_envs_episode_by_default(monkeypatch, capsys):
    """Without --horizon the falsifier's certificate runs the env's whole episode and says so;
    --horizon and --seed reach it as given."""
    from filters.assurance import verify

    received = {}

    def fake_certificate(vf, epsilon, failure_probability, **options):
        received.update(options)
        closed = {"violations": 0, "samples": 10, "level": 0.0, "epsilon": 0.2, "seconds": 0.0}
        return {**closed, "horizon_s": options["horizon_s"]}

    monkeypatch.setattr(verify, "certify_closed_loop", fake_certificate)
    episode = 2.0  # the evaluation's Air3D episode (its eval_env_kwargs)
    assert verify.episode_length("air3d") == episode
    verify.main(["air3d", "--adversary", "falsifier"])
    assert received["horizon_s"] == episode and received["seed"] == 0
    assert f"closed loop over {episode:g} s: the env's episode length" in capsys.readouterr().out
    verify.main(["air3d", "--adversary", "falsifier", "--horizon", "1", "--seed", "5"])
    assert received["horizon_s"] == 1.0 and received["seed"] == 5
    assert "closed loop over 1 s: --horizon" in capsys.readouterr().out


def test_the_certificate_takes_its_calibration_count_and_seed(monkeypatch):
    from filters.assurance import verify

    received = {}

    def fake_certify(vf, epsilon, failure_probability, allowed_violations, **options):
        received.update(options)
        raise SystemExit(0)

    monkeypatch.setattr(verify, "certify", fake_certify)
    monkeypatch.setattr(verify, "_validation_entry", lambda args, vf, backend: {})
    with pytest.raises(SystemExit):
        verify.main(["air3d", "--certify", "--calibration-samples", "2000", "--seed", "3"])
    assert received["calibration_samples"] == 2000 and received["seed"] == 3
    with pytest.raises(SystemExit):
        verify.main(["air3d", "--certify", "--calibration-samples", "0"])
