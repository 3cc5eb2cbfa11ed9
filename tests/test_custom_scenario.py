"""A fifth scenario, defined entirely here, runs through every tool with no file of the package edited.

The system is a Dubins car that must keep out of a disc, with β its speed; the env drives it
east across the arena. It is registered through the public API (``safe_envs.register_scenario``)
and then trained, wrapped, evaluated and verified by the library's own code.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from array_api_compat import array_namespace
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

import filters
import safe_envs
from filters import SafetyFilterWrapper, load_value_function
from filters.assurance.evaluate import evaluate
from filters.assurance.verify import certify, rollout_validation
from filters.training import Trainer, default_config, export_model
from filters.training import main as train_main
from safe_envs.systems import Box, ControlAffineSystem, wrap_angle
from safe_envs.systems.base import constant_bound

torch.set_num_threads(1)


@dataclass(eq=False)
class DubinsDisc(ControlAffineSystem):
    """ẋ = β cos θ, ẏ = β sin θ, θ̇ = ω, |ω| ≤ 2; avoid the disc ‖(x, y)‖ ≤ 0.3; β = speed."""

    name = "dubins_disc"
    state_names = ("x", "y", "theta")
    beta_names = ("speed",)
    control_names = ("turn_rate",)
    state_bounds = ((-1.5, 1.5), (-1.5, 1.5), (-math.pi, math.pi))
    beta_bounds = ((0.5, 1.0),)
    nominal_beta = (0.75,)
    periodic_dims = (2,)
    horizon = 0.5
    problem = "avoid"

    max_turn_rate: float = 2.0
    obstacle_radius: float = 0.3

    def __post_init__(self) -> None:
        bound = self.max_turn_rate
        self.control_set = Box(low=constant_bound(-bound), high=constant_bound(bound), dim=1)

    def drift(self, state, params):
        xp = array_namespace(state)
        heading = state[..., 2]
        return xp.stack([params[..., 0] * xp.cos(heading), params[..., 0] * xp.sin(heading), 0 * heading], axis=-1)

    def control_matrix(self, state, params):
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([zero, zero, zero + 1.0], axis=-1)[..., None]

    def target(self, state, params):
        xp = array_namespace(state)
        return xp.sqrt(state[..., 0] ** 2 + state[..., 1] ** 2) - self.obstacle_radius


class DubinsDiscEnv(safe_envs.ParamEnv):
    """Drive east from the left edge past the disc; β (the speed) follows ``beta_schedule``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}
    reset_options = {"state": 3}
    screen_size = (200, 200)

    def __init__(self, render_mode=None, dt=0.02, max_time=2.0, beta_schedule="random"):
        self._setup(safe_envs.get_system("dubins_disc"), render_mode, dt, max_time)
        self.schedule = self._make_schedule(beta_schedule)
        self.action_space = spaces.Box(-2.0, 2.0, shape=(1,), dtype=np.float32)
        self.observation_space = spaces.Box(-5.0, 5.0, shape=(5,), dtype=np.float32)
        self.state = np.zeros(3)

    def safety_state(self) -> np.ndarray:
        return self.state.copy()

    def _obs(self) -> np.ndarray:
        x, y, theta = self.state
        return np.clip(np.array([x, y, math.cos(theta), math.sin(theta), self.beta[0]], np.float32), -5, 5)

    def _info(self) -> dict[str, Any]:
        clearance = float(self.system.target(self.state, self.beta))
        return {
            "beta": self.beta.copy(),
            "state": self.state.copy(),
            "time": self.time,
            "cost": float(clearance <= 0),
            "clearance": clearance,
            "collision": clearance <= 0,
            "goal_reached": bool(self.state[0] >= 1.2),
        }

    def _reset(self, options):
        start = np.array([-1.2, self.np_random.uniform(-0.4, 0.4), self.np_random.uniform(-0.3, 0.3)])
        self.state = self.system.wrap_state(options.get("state", start))
        self.schedule.reset(self.np_random, self.max_time)
        self.beta = self.schedule(self.time)
        return self._obs(), self._info()

    def _step(self, action):
        control = self.system.control_set.project(action, self.state, self.beta)
        self.state = self.system.wrap_state(
            self.state + self.dt * self.system.dynamics(self.state, control, None, self.beta)
        )
        self.steps += 1
        self.beta = self.schedule(self.time)
        info = self._info()
        terminated = bool(info["collision"] or info["goal_reached"])
        return self._obs(), float(self.dt * self.beta[0]), terminated, bool(self.out_of_time and not terminated), info

    def _draw(self, pygame, gfxdraw):
        surf = pygame.Surface(self.screen_size)
        surf.fill((255, 255, 255))
        scale = self.screen_size[0] / 3.0
        to_px = lambda x, y: (int((x + 1.5) * scale), int((1.5 - y) * scale))  # noqa: E731
        gfxdraw.filled_circle(surf, *to_px(0.0, 0.0), int(self.system.obstacle_radius * scale), (200, 40, 40))
        gfxdraw.filled_circle(surf, *to_px(*self.state[:2]), 4, (40, 90, 200))
        return surf


def drive_east(cores: list[Any], observations: np.ndarray) -> np.ndarray:
    """Task policy: steer the heading back to east (gain 3), whatever lies ahead."""
    headings = np.array([core.state[2] for core in cores])
    return np.clip(-3.0 * wrap_angle(headings), -2.0, 2.0).astype(np.float32)[:, None]


SPEC = safe_envs.ScenarioSpec(
    name="dubins_disc",
    system=DubinsDisc,
    env_id="DubinsDisc-v0",
    entry_point=DubinsDiscEnv,
    task_policy=drive_east,
    failure_key="collision",
    success_key="goal_reached",
    eval_env_kwargs={"max_time": 1.0},
    train_defaults={"hidden_width": 16, "hidden_layers": 2, "steps": 40, "batch_size": 256},
)


@pytest.fixture(scope="module")
def scenario():
    spec = safe_envs.register_scenario(SPEC)
    yield spec
    safe_envs.unregister_scenario(spec.name)


@pytest.fixture(scope="module")
def trained(scenario, tmp_path_factory):
    """A few dozen steps through the trainer's own code (the spec's training defaults)."""
    root = tmp_path_factory.mktemp("dubins")
    trainer = Trainer(default_config("dubins_disc"), root / "run")
    summary = trainer.train(progress=False)
    return export_model(trainer, root / "model", summary)


def test_registration_fills_gymnasium_and_the_registry(scenario):
    assert "dubins_disc" in safe_envs.scenario_names()
    assert safe_envs.get_scenario("dubins_disc") is scenario
    env = gym.make("DubinsDisc-v0", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()
    with pytest.raises(ValueError, match="already registered"):
        safe_envs.register_scenario(SPEC)
    with pytest.raises(ValueError, match="unknown scenario 'dubins'"):
        safe_envs.get_scenario("dubins")


def test_training_through_the_trainer_and_the_cli(scenario, trained, tmp_path):
    vf = load_value_function(trained, expected_scenario="dubins_disc")
    assert vf.scenario == "dubins_disc" and vf.metadata["training_config"]["steps"] == 40
    # the exact boundary condition holds for the new system too: V(x, 0; β) = l(x)
    states = np.random.default_rng(0).uniform(-1.5, 1.5, (64, 3))
    np.testing.assert_allclose(
        vf.value(states, [0.75], horizon=0.0), np.hypot(states[:, 0], states[:, 1]) - 0.3, atol=1e-5
    )
    code = train_main(
        [
            "dubins_disc",
            "--steps",
            "3",
            "--run-dir",
            str(tmp_path / "run"),
            "--out",
            str(tmp_path / "m"),
            "--no-progress",
        ]
    )
    assert code == 0 and load_value_function(tmp_path / "m").scenario == "dubins_disc"


def test_the_filter_wraps_the_new_env_and_steers_away_at_the_boundary(scenario, trained):
    vf = load_value_function(trained)
    env = SafetyFilterWrapper(gym.make("DubinsDisc-v0", beta_schedule="constant"), vf, mode="adaptive")
    # heading straight at the disc from 0.35 m: V is close to l = 0.05 there, the filter takes over
    _, info = env.reset(seed=0, options={"state": (-0.65, 0.0, 0.0)})
    _, _, _, _, info = env.step(np.zeros(1, np.float32))
    assert info["value"] == pytest.approx(float(vf.value(np.array([[-0.65, 0.0, 0.0]]), [0.75])[0]), abs=1e-6)
    assert info["filter_active"] == (info["margin"] <= env.get_wrapper_attr("threshold"))
    # far from the disc the policy's action passes untouched
    env.reset(seed=0, options={"state": (-1.4, 1.4, 0.0)})
    _, _, _, _, far = env.step(np.array([0.5], np.float32))
    assert far["margin"] > env.get_wrapper_attr("threshold") and not far["filter_active"]
    np.testing.assert_array_equal(far["applied_action"], [0.5])


def test_evaluation_and_verification_run_on_the_new_scenario(scenario, trained):
    vf = load_value_function(trained)
    summaries, results = evaluate("dubins_disc", episodes=6, value_function=vf, batch_size=3, progress=False)
    assert set(summaries) == {"none", "nominal", "adaptive"} and len(results) == 18
    assert all(r.steps >= 1 and math.isfinite(r.min_clearance) for r in results)
    assert summaries["none"]["override_fraction"] == 0.0
    certificate = certify(vf, epsilon=0.05, confidence=1e-2, calibration_samples=500, dt=0.01)
    assert certificate.violations == 0 and certificate.level >= 0.0


def test_rollout_validation_agrees_with_what_the_car_can_reach(scenario, trained):
    """The validation's rates bracketed by what holds whatever the car steers: a start inside the
    disc has failed already, and a start farther from the disc than the car drives in the horizon
    (β · T) cannot fail. The model (a few dozen training steps) may be wrong anywhere in between."""
    vf = load_value_function(trained)
    samples = 300
    validation = rollout_validation(vf, samples, seed=0, dt=0.01)
    assert validation["samples"] == samples and validation["dt"] == 0.01
    # its samples: states, then β, uniform in the trained box, from default_rng(seed)
    rng = np.random.default_rng(0)
    system = vf.system
    states = rng.uniform(system.state_low, system.state_high, (samples, system.state_dim))
    speeds = rng.uniform(system.beta_low, system.beta_high, (samples, system.beta_dim))
    accepted = vf.value(states, speeds) > 0  # an avoid problem: V > 0 is the model's "safe"
    assert validation["accepted_fraction"] == accepted.mean()
    assert 0 < accepted.sum() < samples, "both verdicts must occur for the bounds to mean something"

    clearance = np.hypot(states[:, 0], states[:, 1]) - 0.3  # l at the start
    reach = speeds[:, 0] * vf.horizon  # the farthest the car drives within the horizon
    failed_at_start, cannot_fail = clearance < -1e-4, clearance > reach + 1e-4
    rejected = ~accepted
    false_safe, false_unsafe = validation["false_safe_rate"], validation["false_unsafe_rate"]
    # rates of whole samples: a count over the accepted, and over the rejected, states
    assert false_safe * accepted.sum() == pytest.approx(round(false_safe * accepted.sum()), abs=1e-9)
    assert false_unsafe * rejected.sum() == pytest.approx(round(false_unsafe * rejected.sum()), abs=1e-9)
    assert (accepted & failed_at_start).sum() / accepted.sum() <= false_safe
    assert false_safe <= (accepted & ~cannot_fail).sum() / accepted.sum()
    assert (rejected & cannot_fail).sum() / rejected.sum() <= false_unsafe
    assert false_unsafe <= (rejected & ~failed_at_start).sum() / rejected.sum()


def test_a_scenario_registered_in_another_module_reaches_the_clis(tmp_path):
    """A user's plugin module registers the scenario; ``--plugin`` makes the CLIs see it."""
    plugin = tmp_path / "dubins_plugin.py"
    source = open(__file__).read().split("@pytest.fixture")[0]  # the system, env, policy and spec above
    plugin.write_text(source + "\nsafe_envs.register_scenario(SPEC)\n")
    env = {"PYTHONPATH": str(tmp_path), "SDL_VIDEODRIVER": "dummy", "PATH": "/usr/bin:/bin"}
    args = [
        "dubins_disc",
        "--plugin",
        "dubins_plugin",
        "--steps",
        "2",
        "--run-dir",
        str(tmp_path / "r"),
        "--no-progress",
    ]
    script = Path(filters.__file__).resolve().parents[1] / "train_filter.py"
    done = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "r" / "model" / "model.json").exists()
