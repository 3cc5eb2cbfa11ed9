"""ParamAir3D-v1's turn-rate drops wait until the pursuer is far enough for the evader to recover."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import safe_envs
from safe_envs.envs.air3d import ParamAir3DEnv
from safe_envs.envs.air3d_schedules import TUBE_RADII, lowest_admitted_beta, recoverable_beta
from safe_envs.schedules import FunctionSchedule

RADII = dict(TUBE_RADII)


def test_a_drop_is_held_near_the_pursuer_and_falls_as_far_as_the_distance_admits():
    current, scheduled = np.array([[1.0], [1.0], [1.0], [-1.5]]), np.array([[-1.5], [-1.5], [-1.5], [-1.5]])
    distances = np.array([RADII[1.0] - 0.01, RADII[-0.5] + 0.01, RADII[-1.5], 0.3])
    np.testing.assert_array_equal(recoverable_beta(current, scheduled, distances)[:, 0], [1.0, -0.5, -1.5, -1.5])
    # a rise always passes, even next to the pursuer
    assert recoverable_beta(np.array([-1.5]), np.array([0.7]), 0.3)[0] == 0.7
    # between table points only the lower point's radius speaks for β
    assert recoverable_beta(np.array([1.5]), np.array([-0.2]), RADII[0.0] + 0.01)[0] == 0.0
    assert recoverable_beta(np.array([1.5]), np.array([-0.2]), RADII[-0.5] + 0.01)[0] == pytest.approx(-0.2)


def test_the_table_grows_as_beta_falls_and_admits_nothing_inside_the_smallest_tube():
    betas, radii = (np.array(column) for column in zip(*TUBE_RADII, strict=True))
    assert np.all(np.diff(betas) > 0) and np.all(np.diff(radii) <= 0)
    assert betas[0] == -1.5 and betas[-1] == 1.5
    assert lowest_admitted_beta(radii[-1] - 1e-6) == np.inf
    # at exactly a table radius, that β and every smaller tube's β are admitted, nothing larger
    expected = [min(b for b, r in TUBE_RADII if r <= radius) for radius in radii]
    np.testing.assert_array_equal(lowest_admitted_beta(radii), expected)
    assert expected[0] == -1.5 and expected[1] == -1.0


def step_drop_schedule(system):
    """β = 1 for the first step, then −1.5: an engine failure on the first step."""
    low, high, nominal = system.beta_low, system.beta_high, system.nominal_beta
    return FunctionSchedule(low, high, nominal, lambda t: [1.0 if t < 1e-3 else -1.5])


@pytest.mark.parametrize("distance, falls", [(0.6, False), (1.2, True)])
def test_the_env_holds_an_engine_failure_until_the_pursuer_is_clear(distance, falls):
    env = ParamAir3DEnv(dt=0.005, max_time=0.5, recoverable_drops=True)
    env.schedule = step_drop_schedule(env.system)
    # pursuer behind the evader, heading the same way: the distance barely changes in 5 steps
    env.reset(seed=0, options={"relative": (-distance, 0.0, 0.0), "evader": (0.0, 0.0, math.pi / 2)})
    betas = [env.step(np.zeros(1, dtype=np.float32))[4]["beta"][0] for _ in range(5)]
    assert betas == ([-1.5] * 5 if falls else [1.0] * 5)


def test_every_drop_of_the_v1_schedule_leaves_the_pursuer_beyond_the_new_tube():
    """The invariant the rule promises, over whole random -v1 episodes with random actions."""
    env = gym.make("ParamAir3D-v1").unwrapped
    drops = held = 0
    rng = np.random.default_rng(3)
    for seed in range(40):
        env.reset(seed=seed)
        done = False
        while not done:
            before = env.beta.copy()
            _, _, terminated, truncated, info = env.step(rng.uniform(-5.5, 5.5, 1).astype(np.float32))
            done = terminated or truncated
            scheduled = env.schedule(env.time)
            held += int(scheduled[0] < info["beta"][0])
            if info["beta"][0] < before[0]:
                drops += 1
                bound = min(r for b, r in TUBE_RADII if b <= info["beta"][0] + 1e-12)
                assert info["distance"] >= bound
    assert drops > 50 and held > 50  # both the passing and the held drops were exercised


def test_the_vector_env_holds_the_same_drops_as_single_envs():
    system = safe_envs.get_system("air3d")
    distances = (0.6, 0.8, 1.2)
    kwargs = {"max_time": 0.5, "beta_schedule": step_drop_schedule(system)}  # the pure-pursuit pursuer
    native = gym.make_vec("ParamAir3D-v1", num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    singles = [gym.make("ParamAir3D-v1", **kwargs) for _ in distances]
    native.reset(seed=0)
    for index, (env, distance) in enumerate(zip(singles, distances, strict=True)):
        start = {"relative": (-distance, 0.0, 0.0), "evader": (0.0, 0.0, math.pi / 2)}
        env.reset(seed=index, options=start)
        native.reset(options={"reset_mask": np.arange(3) == index, **start})
    actions = np.zeros((3, 1), dtype=np.float32)
    for _ in range(8):
        _, _, _, _, info = native.step(actions)
        single_betas = [env.step(actions[0])[4]["beta"][0] for env in singles]
        np.testing.assert_allclose(info["beta"][:, 0], single_betas, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(info["beta"][:, 0], [1.0, 0.5, -1.5])  # 0.8 m admits β down to 0.5


def test_a_drop_that_would_trap_the_evader_is_held_and_the_adaptive_filter_saves_it():
    """The attack of ``test_evaluation``: safe at β = 1, inside the tube at β = −1.5. Without the rule
    the engine failure makes the episode unrecoverable; with it, β waits and the filter saves it."""
    from filters import load_value_function
    from filters.assurance.rollouts import run_batch
    from safe_envs import get_scenario

    vf = load_value_function("air3d")
    states = np.random.default_rng(4).uniform([-1, -1, -np.pi], [1, 1, np.pi], (20_000, 3))
    between = states[(vf.value(states, [1.0]) > 0.05) & (vf.value(states, [-1.5]) < -0.02)][0]
    outcomes = {}
    for rule in (False, True):
        overrides = {"beta_schedule": step_drop_schedule(vf.system), "max_time": 0.5, "recoverable_drops": rule}
        start = {"relative": between, "evader": np.zeros(3)}
        (outcomes[rule],) = run_batch(
            get_scenario("air3d"), vf, "adaptive", [0], None, env_overrides=overrides, reset_options=[start]
        )
    assert outcomes[False].started_safe and not outcomes[False].recoverable
    assert outcomes[True].started_safe and outcomes[True].recoverable and not outcomes[True].failure


def test_a_recoverable_drops_that_is_not_a_bool_is_refused():
    with pytest.raises(ValueError, match="recoverable_drops"):
        ParamAir3DEnv(recoverable_drops="yes")


def test_the_table_bounds_a_coarse_grid_solvers_tube():
    """Every grid point of a coarse hj_reachability solve with V ≤ LEVEL lies within the table's radius
    of its β, and V varies across half a fine cell by less than LEVEL: beyond the radius V > 0."""
    pytest.importorskip("hj_reachability")
    from benchmarks.air3d_tube_radii import LEVEL, tube_radius

    for beta in (-1.5, 1.0):
        radius, spacing, bound = tube_radius(beta, (53, 53, 25), 1.3)
        assert spacing == pytest.approx(0.05)
        assert radius <= RADII[beta], (beta, radius)
        assert radius >= RADII[beta] - 0.1, "the table is not far from the tube it bounds"
        assert bound * 0.025 / spacing < LEVEL  # V's steps here keep half a 0.025 m cell's change below LEVEL


def test_the_needed_radius_adds_half_a_fine_cells_diagonal_to_the_larger_grid_radius():
    pytest.importorskip("hj_reachability")
    from benchmarks.air3d_tube_radii import needed_radius

    assert needed_radius(1.051, 1.1, 0.025) == pytest.approx(1.12)  # 1.1177 up to 0.01 m
    assert needed_radius(0.702, 0.725, 0.025) == pytest.approx(0.75)  # 0.7427
    assert needed_radius(0.6, 0.6, 0.0) == pytest.approx(0.60)  # on a step it stays


def test_the_failing_engine_benchmark_counts_over_safe_starts_and_asks_for_the_weakest_evader():
    from benchmarks.air3d_failing_engine import table, weakest_after_start
    from filters.assurance.statistics import EpisodeResult, summarize

    assert weakest_after_start(0.0)[0] == 1.0 and weakest_after_start(0.005)[0] == -1.5
    results = [
        EpisodeResult(seed=0, mode="adaptive", failure=True, started_safe=False),
        EpisodeResult(seed=1, mode="adaptive", failure=True, recoverable=False, no_safe_steps=3),
        EpisodeResult(seed=2, mode="adaptive"),
    ]
    row = next(line for line in table({"adaptive": summarize(results)}).splitlines() if line.startswith("| adaptive"))
    assert row == "| adaptive | 2 of 3 | 1 (50.0 %, 9.5–90.5) | 1 | 1 |"
