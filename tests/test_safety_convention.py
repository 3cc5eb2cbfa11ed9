"""One safety convention: the sign, offset and threshold by which the filter and the training
statistics read a model's value in an env (here the human–robot one, whose model is a reach
problem of the human and an unsafe set for the robot)."""

from __future__ import annotations

import numpy as np
import pytest

import safe_envs
from filters import load_value_function
from filters.guard.convention import safety_convention


def test_one_convention_gives_the_human_robot_margin_its_sign_and_offset():
    """The robot keeps *out* of the human's reach tube: V − 0.3 m must exceed the default margin
    (the robot's own motion is the trajectory check's, not a margin's)."""
    vf = load_value_function("human_robot")
    env = safe_envs.get_scenario("human_robot").make_env(vf).unwrapped
    convention = safety_convention(vf, env)
    assert convention.sign == 1.0 and convention.offset == pytest.approx(0.3)
    assert convention.threshold == pytest.approx(1e-3)
    # the model alone is a reach problem: its own verdicts ("reachable") sit on the other side
    assert safety_convention(vf).sign == -1.0
    env.reset(seed=0, options={"robot": (0.0, -1.6, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    _, margin = convention.query(vf, [env])
    assert margin[0] > convention.threshold  # 2.3 m apart: safe


def test_started_safe_follows_the_env_convention_for_human_robot():
    """The training statistics' "started safe" reads V with the env's sign and offset, not the
    model's reach sign: far from the human is safe, inside its tube is not."""
    from filters.rl.env_factories import make_env

    vf = load_value_function("human_robot")
    env = make_env("human_robot", "adaptive", vf)
    stats = env.env
    env.reset(seed=0, options={"robot": (1.8, -1.8, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    assert stats.started_safe is True, "a robot 3.9 m from the human starts safe"
    env.reset(seed=0, options={"robot": (-1.2, 0.0, np.pi / 2), "human": (-1.6, 0.0), "belief": 0.9})
    assert stats.started_safe is False, "a robot 0.4 m ahead of a walking human starts inside its tube"


def test_the_model_sign_is_its_problem_and_agrees_with_the_convention():
    """``ValueFunction.tube_sign`` is the model-alone convention's sign: +1 for an avoid model
    (Air3D), −1 for a reach model (the rocket, the human's FRT)."""
    for scenario, sign in (("air3d", 1.0), ("rocket_landing", -1.0), ("human_robot", -1.0)):
        vf = load_value_function(scenario)
        assert vf.tube_sign == sign == safety_convention(vf).sign


def test_the_wrappers_carry_the_convention_their_filter_settled_for_the_env():
    """The convention travels with the decision: both wrappers expose the one their filter settled
    in ``check_env`` (the env's offset and sign, an explicit threshold kept), not a recomputed one."""
    import gymnasium as gym

    from filters import SafetyFilterVectorWrapper, SafetyFilterWrapper

    vf = load_value_function("human_robot")
    single = SafetyFilterWrapper(safe_envs.get_scenario("human_robot").make_env(vf), vf, threshold=0.25)
    assert single.convention is single.safety_filter.convention
    assert (single.convention.sign, single.convention.threshold) == (1.0, 0.25)
    assert single.convention.offset == pytest.approx(0.3)  # the env's, which the model alone lacks
    vector = SafetyFilterVectorWrapper(
        gym.make_vec("ParamHumanRobot-v0", 2, vectorization_mode="vector_entry_point"), vf
    )
    assert vector.convention is vector.safety_filter.convention
    assert vector.convention == safety_convention(vf, vector.env.unwrapped.single_env)


def test_only_the_decision_the_engine_the_statistics_and_the_labels_settle_a_convention():
    """Every other reader takes the convention from a filter or the model's sign (issue #44, item 3):
    the call sites of ``safety_convention(`` in the packages are these and no more (the driver of
    the evaluation, where no filter runs, labels the starts a region certificate covers)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    calls = {}
    for package in ("filters", "safe_envs"):
        for path in (root / package).rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            count = text.count("safety_convention(") - text.count("def safety_convention(")
            if count:
                calls[path.relative_to(root).as_posix()] = count
    assert calls == {
        "filters/guard/decision.py": 2,  # before and after check_env binds the filter to an env
        "filters/assurance/engine.py": 1,  # the model's own convention, where a loop runs unfiltered
        "filters/rl/episode_statistics.py": 2,  # once per env (single) and per sub-env (vector)
        "filters/assurance/start_labels.py": 1,  # the evaluation's driver labels region-certified starts
    }
