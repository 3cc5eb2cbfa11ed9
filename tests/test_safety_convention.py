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
