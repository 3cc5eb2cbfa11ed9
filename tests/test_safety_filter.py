"""The safety filter: least-restrictive switching, adaptive vs nominal β, smooth variants, vector envs."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import safe_envs  # noqa: F401
from filters import SafetyFilterWrapper, load_value_function
from filters.assurance.input_sets import action_box
from filters.guard.lookahead_holds import held_scores
from filters.guard.safety_filter import SafetyFilter

torch.set_num_threads(1)


def air3d(vf, **kwargs):
    kwargs.setdefault("beta_schedule", "constant")
    kwargs.setdefault("value_function", vf)
    return gym.make("ParamAir3D-v0", **kwargs)


def test_policy_passes_far_from_the_tube_and_is_overridden_at_its_boundary(vf):
    env = SafetyFilterWrapper(air3d(vf, pursuer="random"), vf, threshold=0.05)
    far = {"evader": (0.0, 0.0, np.pi / 2), "relative": (-0.9, 0.0, 0.0)}  # pursuer behind, same heading
    env.reset(seed=0, options=far)
    _, _, _, _, info = env.step(np.array([1.234], dtype=np.float32))
    assert info["value"] > 0.05 and not info["filter_active"]
    np.testing.assert_allclose(info["control"], [1.234], rtol=1e-6)

    near = {"evader": (0.0, 0.0, np.pi / 2), "relative": (0.45, 0.0, np.pi)}  # head-on, close
    env.reset(seed=0, options=near)
    core = env.unwrapped
    expected = vf.optimal_control(core.safety_state()[None], core.beta)[0]
    _, _, _, _, info = env.step(np.array([0.0], dtype=np.float32))
    assert info["margin"] <= 0.05 and info["filter_active"]
    np.testing.assert_allclose(info["applied_action"], expected, rtol=1e-5)
    assert abs(info["control"][0]) == pytest.approx(4 + core.nominal_beta[0], rel=1e-6)  # bang-bang escape


def test_adaptive_queries_the_true_beta_and_nominal_the_frozen_one(vf):
    for mode, expected in (("adaptive", -1.5), ("nominal", 1.0)):
        env = SafetyFilterWrapper(air3d(vf, beta_schedule="engine_failure"), vf, mode=mode)
        env.reset(seed=0)
        env.step(np.zeros(1, dtype=np.float32))  # t = dt: the failure has begun
        _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert info["beta_used"][0] == pytest.approx(expected)
    env = SafetyFilterWrapper(air3d(vf), vf, mode="nominal", nominal_beta=[0.25])
    _, info = env.reset(seed=0)
    assert info["beta_used"][0] == pytest.approx(0.25)


def test_the_adaptive_filter_keeps_safe_starts_collision_free(vf):
    """From states the model calls safe with some room, a worst-case pursuer never gets through."""
    rng = np.random.default_rng(0)
    starts = 0
    while starts < 12:
        relative = (*rng.uniform(-0.9, 0.9, 2), rng.uniform(-np.pi, np.pi))
        beta = rng.uniform(-1.5, 1.5)
        if vf.value(np.array([relative]), [beta])[0] < 0.05:
            continue
        starts += 1
        env = SafetyFilterWrapper(air3d(vf, dt=0.005, max_time=1.5), vf, mode="adaptive")
        env.unwrapped.schedule.value = np.array([beta])
        env.reset(seed=starts, options={"evader": (0.0, 0.0, 0.0), "relative": relative})
        env.unwrapped.beta = np.array([beta])
        for _ in range(300):
            # the policy steers straight at the pursuer: only the filter keeps the evader safe
            x1, x2, _ = env.unwrapped.safety_state()
            action = np.array([np.clip(8 * np.arctan2(x2, x1), -5.5, 5.5)], dtype=np.float32)
            _, _, terminated, truncated, info = env.step(action)
            assert not info["collision"], f"collision from a start the model calls safe: {relative}, beta={beta}"
            if terminated or truncated:
                break


def test_blend_mixes_policy_and_safe_action_inside_the_band(vf):
    env = SafetyFilterWrapper(air3d(vf, pursuer="random"), vf, threshold=0.0, smoothing="blend", blend_width=10.0)
    env.reset(seed=0, options={"evader": (0.0, 0.0, 0.0), "relative": (0.8, 0.3, 2.0)})
    core = env.unwrapped
    margin = vf.value(core.safety_state()[None], core.beta)[0]
    safe = vf.optimal_control(core.safety_state()[None], core.beta)[0]
    assert 0 < margin < 10.0
    weight = (10.0 - margin) / 10.0
    _, _, _, _, info = env.step(np.array([0.0], dtype=np.float32))
    np.testing.assert_allclose(info["applied_action"], weight * safe, rtol=1e-4)


def test_cbf_projection_satisfies_the_barrier_condition(vf):
    """Where the projected control is within bounds, ṁ ≥ −α (m − threshold) holds under the worst pursuer."""
    rng = np.random.default_rng(1)
    states = np.column_stack([rng.uniform(-1, 1, (400, 2)), rng.uniform(-np.pi, np.pi, 400)])
    params = rng.uniform(-1.5, 1.5, (400, 1))
    keep = vf.value(states, params) > 0.01
    states, params = states[keep], params[keep]

    class Core:  # a minimal stand-in for env.unwrapped at a given state
        action_space = gym.spaces.Box(-5.5, 5.5, (1,), np.float32)
        safety_horizon, safety_offset, action_is_control = None, 0.0, True

        def __init__(self, state, beta):
            self.state, self.beta = state, beta

        def safety_state(self):
            return self.state

    cores = [Core(s, b) for s, b in zip(states, params, strict=True)]
    rate = 5.0
    cbf = SafetyFilter(vf, threshold=0.01, smoothing="cbf", cbf_rate=rate)
    policy = (rng.uniform(-1, 1, (len(cores), 1)) * (4 + params)).astype(np.float32)  # within the bound
    applied, details = cbf.filter(cores, policy)
    value, gradient = vf.value_and_gradient(states, params)
    system = vf.system
    disturbance = system.optimal_disturbance(states, gradient, params)
    margin_rate = np.sum(gradient * system.dynamics(states, applied.astype(np.float64), disturbance, params), axis=1)
    bound = 4 + params[:, 0]
    inside = np.abs(applied[:, 0]) < bound - 1e-3  # the projection was not cut by saturation
    assert inside.sum() > 20
    assert np.all(margin_rate[inside] >= -rate * (value[inside] - 0.01) - 1e-3)
    # and it changes the policy only where the policy alone would violate the condition
    policy_rate = np.sum(gradient * system.dynamics(states, policy.astype(np.float64), disturbance, params), axis=1)
    untouched = policy_rate >= -rate * (value - 0.01) + 1e-6
    np.testing.assert_allclose(applied[untouched], policy[untouched], atol=1e-5)


def test_wrapper_works_in_sb3_and_gymnasium_vector_envs(vf):
    from stable_baselines3.common.vec_env import DummyVecEnv

    def make():
        return SafetyFilterWrapper(air3d(vf, dt=0.01), vf)

    vec = DummyVecEnv([make, make])
    vec.reset()
    _, _, _, infos = vec.step(np.zeros((2, 1), dtype=np.float32))
    assert all("filter_active" in info and "value" in info for info in infos)
    gym_vec = gym.vector.SyncVectorEnv([make, make])
    gym_vec.reset(seed=0)
    _, _, _, _, info = gym_vec.step(np.zeros((2, 1), dtype=np.float32))
    assert info["filter_active"].shape == (2,)


def test_bad_configurations_are_refused(vf):
    with pytest.raises(ValueError, match="mode"):
        SafetyFilterWrapper(air3d(vf), vf, mode="optimistic")
    with pytest.raises(ValueError, match="smoothing"):
        SafetyFilterWrapper(air3d(vf), vf, smoothing="qp")
    with pytest.raises(ValueError, match="simulates 'human_robot'"):
        SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), vf)
    with pytest.raises(ValueError, match="safety interface"):
        SafetyFilterWrapper(gym.make("Pendulum-v1"), vf)


def test_human_robot_filter_keeps_the_robot_out_of_the_human_tube():
    """The FRT is a reach problem of the human but an unsafe set for the robot: margin = V − r, and
    the reach certificate (about 'reachable' verdicts) does not set this filter's threshold."""
    hri = load_value_function("human_robot")
    env = SafetyFilterWrapper(gym.make("ParamHumanRobot-v0", beta_schedule="constant"), hri)
    assert env.safety_filter.sign == 1.0
    assert env.threshold == pytest.approx(1e-3) and env.safety_filter.method == "trajectory"
    assert SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), hri, threshold=0.05).threshold == 0.05
    # robot right in front of the human: inside the inflated tube, the filter must act
    env.reset(seed=0, options={"robot": (-0.7, 0.0, np.pi), "human": (-1.0, 0.0), "belief": 0.9})
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["margin"] < 0 and info["filter_active"]
    # robot far away: the policy passes
    env.reset(seed=0, options={"robot": (1.5, -1.5, np.pi / 2), "human": (-1.5, 0.0), "belief": 0.9})
    _, _, _, _, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["margin"] > 0 and not info["filter_active"]


@pytest.mark.parametrize("scenario", ["air3d", "rocket_landing", "three_vehicle"])
def test_lookahead_candidates_lie_in_the_input_sets(scenario):
    model = load_value_function(scenario)
    system = model.system
    rng = np.random.default_rng(0)
    states = rng.uniform(system.state_low, system.state_high, (20, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (20, system.beta_dim))
    _, gradient = model.value_and_gradient(states, params)
    safety = SafetyFilter(model, method="lookahead")
    policy = rng.uniform(-1e3, 1e3, (20, system.control_dim))  # far outside: it is projected
    controls, disturbances = safety._candidate_inputs(states, params, gradient, policy)
    for k in range(controls.shape[1]):
        np.testing.assert_allclose(
            system.control_set.project(controls[:, k], states, params), controls[:, k], atol=1e-9
        )
    np.testing.assert_allclose(controls[:, 1], system.optimal_control(states, gradient, params), atol=1e-9)
    if disturbances is not None:
        np.testing.assert_allclose(disturbances[:, 0], system.optimal_disturbance(states, gradient, params), atol=1e-9)


def test_lookahead_passes_a_safe_policy_and_replaces_one_that_walks_into_the_tube(vf):
    safety = SafetyFilterWrapper(air3d(vf, pursuer="random"), vf, method="lookahead", threshold=0.02)
    safety.reset(seed=0, options={"evader": (0.0, 0.0, np.pi / 2), "relative": (-0.9, 0.0, 0.0)})
    _, _, _, _, info = safety.step(np.array([1.234], dtype=np.float32))
    assert not info["filter_active"]
    np.testing.assert_allclose(info["control"], [1.234], rtol=1e-6)
    # head-on at 0.5 m: going straight is unsafe; the override must do better than the policy
    core = safety.unwrapped
    safety.reset(seed=0, options={"evader": (0.0, 0.0, np.pi / 2), "relative": (0.5, 0.0, np.pi)})
    state, beta = core.safety_state()[None], core.beta[None]
    _, gradient = vf.value_and_gradient(state, beta)
    f = safety.safety_filter
    scores = f._successor_margins(state, beta, *f._candidate_inputs(state, beta, gradient, np.zeros((1, 1))), None)
    worst = scores.min(axis=2)[0]
    _, _, _, _, info = safety.step(np.zeros(1, dtype=np.float32))
    assert worst[0] <= f.threshold and info["filter_active"]
    chosen = info["applied_action"]
    candidates = f._candidate_inputs(state, beta, gradient, np.zeros((1, 1)))[0][0]
    index = int(np.argmin(np.abs(candidates[:, 0] - chosen[0])))
    assert worst[index] == pytest.approx(worst[1:].max()) and worst[index] > worst[0]


def test_lookahead_needs_a_control_action_and_no_smoothing(vf):
    with pytest.raises(ValueError, match="smoothing"):
        SafetyFilter(vf, method="lookahead", smoothing="cbf")
    with pytest.raises(ValueError, match="method"):
        SafetyFilter(vf, method="psychic")
    hri = load_value_function("human_robot")
    with pytest.raises(ValueError, match="control"):
        SafetyFilterWrapper(gym.make("ParamHumanRobot-v0"), hri, method="lookahead")


@pytest.mark.parametrize("scenario", ["air3d", "three_vehicle"])
def test_box_lookahead_without_gradient_decides_as_with_it(scenario):
    """A box's vertices contain u*(∇V) and d*(∇V) for every ∇V, so dropping the gradient from the
    candidates changes no decision: the same verdict on the policy and the same best score."""
    model = load_value_function(scenario)
    system = model.system
    env_id = {"air3d": "ParamAir3D-v0", "three_vehicle": "ParamThreeVehicle-v0"}[scenario]
    safety = SafetyFilterWrapper(gym.make(env_id), model, method="lookahead").safety_filter
    assert safety.gradient_free
    rng = np.random.default_rng(1)
    states = rng.uniform(system.state_low, system.state_high, (400, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (400, system.beta_dim))
    policy = rng.uniform(system.control_set.low(states, params), system.control_set.high(states, params))
    _, gradient = model.value_and_gradient(states, params)
    scores = {}
    for name, grad in (("with", gradient), ("without", None)):
        controls, disturbances = safety._candidate_inputs(states, params, grad, policy)
        scores[name] = safety._successor_margins(states, params, controls, disturbances, None).min(axis=2)
    # the network computes in float32, and a row's last bits depend on its place in the batch
    # (BLAS blocks rows): the two batches differ in size, so agreement is to float32 rounding
    np.testing.assert_allclose(scores["with"][:, 0], scores["without"][:, 0], atol=1e-6)  # the policy's own
    np.testing.assert_allclose(scores["with"][:, 1:].max(axis=1), scores["without"][:, 1:].max(axis=1), atol=1e-6)
    # and the filter asks for no gradient at all on this path
    called = []
    safety._lookahead_band = np.inf  # the look-ahead runs whatever the state's margin
    original = model.value_and_gradient
    model.value_and_gradient = lambda *a, **k: called.append(1) or original(*a, **k)
    try:
        core = gym.make(env_id).unwrapped
        core.reset(seed=0)
        safety.filter([core], np.zeros((1, system.control_dim), np.float32))
    finally:
        del model.value_and_gradient
    assert not called


@pytest.mark.parametrize("scenario", ["air3d", "rocket_landing", "three_vehicle"])
def test_two_query_lookahead_decides_as_scoring_every_candidate_at_once(scenario):
    """The look-ahead scores the policy first and the other candidates only where it fails: the
    verdict and the replacement equal those of the exhaustive minimax over all candidates in one
    query (to float32 rounding, which depends on a row's place in the batch)."""
    model = load_value_function(scenario)
    system = model.system
    safety = SafetyFilter(model, method="lookahead")
    rng = np.random.default_rng(7)
    count = 300
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    space = action_box(system)
    policy = rng.uniform(space.low, space.high, (count, system.control_dim))
    policy[::17] = np.nan  # not finite: scored as u*, and replaced
    _, gradient = model.value_and_gradient(states, params)
    gradient = None if safety.gradient_free else gradient
    safe, policy_safe, found = safety._lookahead(space, states, params, gradient, policy.astype(np.float32), None)

    controls, disturbances = safety._candidate_inputs(states, params, gradient, policy)
    margins = safety._successor_margins(states, params, controls, disturbances, None)
    scores = margins.min(axis=2)
    # the replacement's score: its held paths' (filters.guard.lookahead_holds)
    held = held_scores(safety, states, params, controls[:, 1:], disturbances, None, margins[:, 1:])
    expected_safe = scores[:, 0] > safety.threshold
    decided = np.abs(scores[:, 0] - safety.threshold) > 1e-5  # away from float32 ties
    np.testing.assert_array_equal(policy_safe[decided], expected_safe[decided])
    assert (~policy_safe).sum() > 10 and policy_safe.sum() > 10  # both branches are exercised
    replaced = ~expected_safe & decided
    best = scores[:, 1:].max(axis=1)
    chosen = controls[np.arange(count)[:, None], np.arange(1, controls.shape[1])[None]]
    # the chosen replacement's held paths score the best of the other candidates'
    index = np.argmin(np.abs(chosen - np.asarray(safe, np.float64)[:, None, :]).sum(axis=2), axis=1)
    np.testing.assert_allclose(held[np.arange(count), index][replaced], held.max(axis=1)[replaced], atol=1e-5)
    # a safe option exists where the policy passes or some other candidate beats the threshold
    # (away from float32 ties); where none does, the filter says so (info["no_safe_action"])
    exists = expected_safe | (best > safety.threshold)
    clear_cut = decided & (np.abs(best - safety.threshold) > 1e-5)
    np.testing.assert_array_equal(found[clear_cut], exists[clear_cut])
    assert (~found).sum() > 0 and found.sum() > 0, "the cases must hold rows with and without a safe option"
