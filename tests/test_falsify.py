"""The search-based falsifier of the filtered closed loop (filters.assurance.falsify)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from filters import load_value_function
from filters.assurance.falsify import falsify, optimal_policy, rollout
from filters.assurance.sampling import sample_accepted, sample_domain
from filters.assurance.search import SearchSettings
from safe_envs.systems.air3d import Air3D

torch.set_num_threads(1)

LOOP = {"horizon_s": 1.0, "dt": 0.01}


def _inside_tube(vf, count: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """States the model calls unsafe (V < −0.03) that have not failed yet (l > 0.1)."""
    rng = np.random.default_rng(seed)
    states = rng.uniform(vf.system.state_low, vf.system.state_high, (4000, 3))
    params = rng.uniform(vf.system.beta_low, vf.system.beta_high, (4000, 1))
    keep = (vf.value(states, params) < -0.03) & (vf.system.target(states, params) > 0.1)
    return states[keep][:count], params[keep][:count]


def test_unfiltered_loop_inside_the_tube_fails_and_cem_beats_random_shooting(air3d):
    """With the filter off and the model's own u* as the evader, the search finds the tube's failures;
    CEM is never worse for the attacker than random shooting's round, and beats it on an equal budget."""
    starts, params = _inside_tube(air3d, 12)
    common = {**LOOP, "filter": None, "policy": optimal_policy(air3d), "model_adversary": False, "seed": 0}
    shooting = falsify(air3d, starts, params, method="random", samples=8, **common)
    same_budget = falsify(air3d, starts, params, method="random", samples=24, **common)
    cem = falsify(air3d, starts, params, method="cem", samples=8, rounds=3, **common)
    assert cem.violations >= 0.75 * len(starts) and cem.failed.sum() == np.sum(cem.outcome <= 0)
    assert np.all(cem.outcome <= shooting.outcome + 1e-12)  # CEM's first round is random shooting's
    assert cem.outcome.mean() <= same_budget.outcome.mean()
    assert np.all(np.diff(cem.worst_by_round, axis=0) <= 1e-12)  # the best so far is kept
    assert cem.rollouts == same_budget.rollouts == 24 * len(starts) and not cem.filtered


def test_worst_case_is_at_least_as_strong_as_the_models_own_adversary(air3d):
    """From certified starts, the found worst case is ≤ the outcome under d* feedback and under zero
    disturbance, d*'s candidate agrees with a separate d* rollout, and the found sequence replays."""
    starts, params = sample_accepted(air3d, 6, air3d.certified_level, np.random.default_rng(1))
    result = falsify(air3d, starts, params, policy="zero", samples=8, rounds=2, **LOOP)
    model = rollout(air3d, starts, params, "model", policy="zero", **LOOP).outcome
    zero = rollout(air3d, starts, params, None, policy="zero", **LOOP).outcome
    assert result.filtered and np.all(result.start_margin > result.threshold)
    assert result.model_adversary_outcome == pytest.approx(model, abs=1e-5)
    assert np.all(result.outcome <= result.model_adversary_outcome + 1e-12)
    assert np.all(result.outcome <= zero + 1e-9)
    assert result.outcome.mean() < zero.mean()
    replay = rollout(air3d, starts, params, result.disturbances, policy="zero", **LOOP)
    assert replay.outcome == pytest.approx(result.outcome, abs=1e-5)
    assert np.all(np.abs(result.disturbances) <= air3d.system.pursuer_turn_rate + 1e-12)
    low, high = result.ci
    assert low <= result.rate <= high and result.summary()["starts"] == 6


@pytest.mark.parametrize("filtered", [False, True])
def test_pursuer_behind_with_the_same_heading_keeps_its_distance(air3d, filtered):
    """Closed form: both go straight at the same speed and heading, so the distance stays 0.8 (l = 0.55)."""
    start, beta = np.array([[-0.8, 0.0, 0.0]]), np.array([1.0])
    kwargs = {**LOOP, "policy": "zero", "filter": "default" if filtered else None}
    for disturbance in (None, np.zeros((1, 1, 1))):
        result = rollout(air3d, start, beta, disturbance, **kwargs)
        assert result.targets == pytest.approx(np.full((1, 101), 0.55), abs=1e-12)
    # the falsifier itself, against a pursuer whose turn-rate bound is 0 (the disturbance fixed at 0)
    fixed = copy.copy(air3d)
    fixed.system = Air3D(pursuer_turn_rate=0.0)
    found = falsify(fixed, start, beta, policy="zero", safety_filter=None, samples=4, rounds=2, **LOOP)
    assert found.outcome == pytest.approx([0.55], abs=1e-12) and not found.failed.any()
    assert np.all(found.disturbances == 0.0)


def test_reach_problem_with_an_adversarial_pad_schedule():
    """Rocket (reach, no disturbance): β varies within its bounds after the first segment, failure is a
    miss (outcome > 0), and the found schedule replays under the same random policy."""
    vf = load_value_function("rocket_landing")
    starts, params = sample_accepted(vf, 3, -vf.certified_level, np.random.default_rng(1))
    result = falsify(vf, starts, params, samples=6, rounds=2, segments=4, vary_beta=True, seed=5, **LOOP)
    assert result.disturbances is None and result.model_adversary_outcome is None
    assert np.all(result.betas >= vf.system.beta_low) and np.all(result.betas <= vf.system.beta_high)
    assert np.allclose(result.betas[:, :25, 0], params[:, :1])  # the first segment keeps the certified β
    assert np.array_equal(result.failed, result.outcome > 0)
    replay = rollout(vf, starts, params, None, betas=result.betas, policy="random", seed=5, **LOOP)
    assert replay.outcome == pytest.approx(result.outcome, abs=1e-5)


def test_certified_moves_only_keeps_every_realised_pad_move_inside_the_certified_set():
    """With certified_moves_only, every pad move the search realises leaves the rocket certified-reachable
    at the time left (V < δ at the new β); an unrestricted search from the same starts moves the pad
    where V ≥ δ. States along the replay are read through a recording policy (zero actions)."""
    vf = load_value_function("rocket_landing")
    starts, params = sample_accepted(vf, 4, -vf.certified_level, np.random.default_rng(2))
    kwargs = dict(samples=6, rounds=2, segments=4, vary_beta=True, policy="zero", seed=3, **LOOP)

    def worst_value_after_moves(betas) -> float:
        visited = []

        def recording_policy(states, beta, t):
            visited.append((t, states, beta))
            return np.zeros((len(states), 2))

        rollout(vf, starts, params, None, betas=betas, policy=recording_policy, **LOOP)
        worst = -np.inf
        for (_, _, before), (t, states, after) in zip(visited[:-1], visited[1:], strict=True):
            moved = np.any(after != before, axis=1)
            if moved.any():
                tau = max(LOOP["horizon_s"] - t, 0.0)
                values = vf.with_options(outside_states="extrapolate").value(states[moved], after[moved], horizon=tau)
                worst = max(worst, float(values.max()))
        return worst

    restricted = falsify(vf, starts, params, certified_moves_only=True, **kwargs)
    free = falsify(vf, starts, params, **kwargs)
    assert worst_value_after_moves(restricted.betas) < vf.certified_level
    assert worst_value_after_moves(free.betas) >= vf.certified_level
    with pytest.raises(ValueError, match="certified_moves_only restricts β schedules"):
        falsify(vf, starts, params, certified_moves_only=True, **LOOP)


def test_chunks_do_not_change_the_result(air3d):
    starts, params = _inside_tube(air3d, 5, seed=4)
    common = {**LOOP, "filter": None, "samples": 4, "rounds": 2, "seed": 2}
    whole = falsify(air3d, starts, params, **common)
    pieces = falsify(air3d, starts, params, chunk_rows=4, **common)
    assert pieces.outcome == pytest.approx(whole.outcome, abs=1e-6)


def test_the_search_settings_as_one_object_as_keywords_or_by_their_former_name_search_alike(air3d):
    """settings=SearchSettings(...), the fields one by one (replacing those of settings), and the
    deprecated iterations= (with a warning) give the same arrays; an unknown keyword is a TypeError."""
    starts, params = _inside_tube(air3d, 3, seed=5)
    common = {**LOOP, "horizon_s": 0.3, "filter": None, "policy": "zero"}
    settings = SearchSettings(samples=4, rounds=2, segments=3, seed=1)
    whole = falsify(air3d, starts, params, settings, **common)
    by_keyword = falsify(air3d, starts, params, samples=4, rounds=2, segments=3, seed=1, **common)
    replaced = falsify(
        air3d, starts, params, SearchSettings(samples=9, rounds=2, segments=3), samples=4, seed=1, **common
    )
    with pytest.warns(DeprecationWarning, match="iterations= is deprecated, pass rounds=") as caught:
        former = falsify(air3d, starts, params, samples=4, iterations=2, segments=3, seed=1, **common)
    assert caught[0].filename == __file__  # the warning points at the call
    for other in (by_keyword, replaced, former):
        np.testing.assert_array_equal(other.outcome, whole.outcome)
        np.testing.assert_array_equal(other.disturbances, whole.disturbances)
        np.testing.assert_array_equal(other.worst_by_round, whole.worst_by_round)
    assert whole.worst_by_round.shape == (2, 3) and whole.rollouts == 3 * 4 * 2 and whole.segments == 3
    with pytest.raises(TypeError, match="'sample'"):
        falsify(air3d, starts, params, sample=4, **common)
    with pytest.raises(TypeError, match="both rounds= and its former name iterations="):
        falsify(air3d, starts, params, rounds=2, iterations=2, **common)
    with pytest.raises(TypeError, match="settings must be a SearchSettings"):
        falsify(air3d, starts, params, {"samples": 4}, **common)
    shooting = falsify(air3d, starts, params, settings, method="random", **common)
    assert shooting.worst_by_round.shape == (1, 3) and shooting.rollouts == 3 * 4
    np.testing.assert_array_equal(shooting.worst_by_round[0], whole.worst_by_round[0])  # CEM's round one


def test_the_closed_loop_certificate_takes_rounds_and_its_former_name_iterations(air3d):
    from filters.assurance.certificates import certify_closed_loop

    common = {"epsilon": 0.4, "confidence": 0.2, "samples": 4, "segments": 2, "horizon_s": 0.3, "seed": 2}
    record = certify_closed_loop(air3d, rounds=2, **common)
    with pytest.warns(DeprecationWarning, match="certify_closed_loop: iterations= is deprecated") as caught:
        former = certify_closed_loop(air3d, iterations=2, **common)
    assert caught[0].filename == __file__
    assert {**former, "seconds": 0} == {**record, "seconds": 0}
    assert "4 sequences x 2 rounds, 2 segments" in record["adversary"]
    with pytest.raises(ValueError, match="elite_fraction"):
        certify_closed_loop(air3d, elite_fraction=2.0, **common)


def test_bad_input_names_the_argument(air3d):
    starts, params = np.zeros((4, 3)) + [0.6, 0.0, 0.0], np.ones((4, 1))
    with pytest.raises(ValueError, match="starts"):
        falsify(air3d, np.zeros((4, 2)), params, **LOOP)
    with pytest.raises(ValueError, match="starts"):
        falsify(air3d, np.zeros(3), params, **LOOP)
    with pytest.raises(ValueError, match="starts"):
        falsify(air3d, np.full((4, 3), np.nan), params, **LOOP)
    with pytest.raises(ValueError, match="params"):
        falsify(air3d, starts, np.ones((4, 2)), **LOOP)
    with pytest.raises(ValueError, match="params"):
        falsify(air3d, starts, np.full((4, 1), 3.0), **LOOP)
    with pytest.raises(TypeError, match="starts"):
        falsify(air3d, "states", params, **LOOP)
    for name, value in [("method", "grid"), ("samples", 0), ("rounds", 0), ("segments", 500), ("elite_fraction", 0.0)]:
        with pytest.raises(ValueError, match=name):
            falsify(air3d, starts, params, **{**LOOP, name: value})
    with pytest.raises(ValueError, match="policy"):
        falsify(air3d, starts, params, policy="greedy", **LOOP)
    with pytest.raises(ValueError, match="filter"):
        falsify(air3d, starts, params, safety_filter="on", **LOOP)
    with pytest.raises(ValueError, match="dt"):
        falsify(air3d, starts, params, horizon_s=1.0, dt=-0.01)
    with pytest.raises(ValueError, match="disturbance"):
        rollout(air3d, starts, params, np.zeros((4, 2, 3)), **LOOP)
    with pytest.raises(ValueError, match="policy"):
        rollout(air3d, starts, params, policy=lambda x, b, t: np.zeros((1, 5)), safety_filter=None, **LOOP)
    rocket = load_value_function("rocket_landing")
    with pytest.raises(ValueError, match="vary_beta"):
        falsify(rocket, np.tile(rocket.system.state_low, (2, 1)), np.zeros((2, 1)), **LOOP)


def test_closed_loop_starts_are_judged_as_the_filter_reads_them():
    """Three vehicles: the filter reads the canonical pose (closest pair centred, the third car
    projected onto the box), where V can be lower than at the sampled pose itself. A start that
    only the raw pose calls safe is one the filter already calls unsafe: the falsifier reports it
    as not accepted, and the certified starts exclude it."""
    vf = load_value_function("three_vehicle")
    level = vf.certified_level
    states, params = sample_domain(vf, 4000, np.random.default_rng(0))
    canonical = vf.system.canonical_state(states)
    raw_safe = vf.value(states, params) > level
    filter_safe = vf.with_options(outside_states="extrapolate").value(canonical, params) > level
    fooled = np.flatnonzero(raw_safe & ~filter_safe)
    assert fooled.size > 20  # a few per cent of the raw-safe starts
    result = falsify(
        vf, states[fooled[:3]], params[fooled[:3]], horizon_s=0.1, dt=0.02, samples=2, rounds=1, segments=1
    )
    assert not result.accepted.any()
    picked, picked_params = sample_accepted(vf, 200, level, np.random.default_rng(1), as_filtered=True)
    judged = vf.with_options(outside_states="extrapolate").value(vf.system.canonical_state(picked), picked_params)
    assert np.all(judged > level)


def test_the_human_reach_claim_holds_under_moving_beta_over_the_models_horizon_not_a_shorter_episode():
    """Human FRT (reach, 1.5 s): from starts certified reachable (V < δ at τ = T), a random heading
    under the filter arrives within T against position/belief schedules of certified moves, while a 1 s
    episode misses from many of the same starts (they need the whole T): an episode shorter than the
    model's horizon is not a test of its reach claim."""
    vf = load_value_function("human_robot")
    starts, params = sample_accepted(vf, 24, -vf.certified_level, np.random.default_rng(3), as_filtered=True)
    kwargs = dict(dt=0.01, samples=6, rounds=2, segments=4, vary_beta=True, certified_moves_only=True, seed=4)
    over_horizon = falsify(vf, starts, params, horizon_s=vf.horizon, **kwargs)
    shorter = falsify(vf, starts, params, horizon_s=1.0, **kwargs)
    assert vf.horizon == pytest.approx(1.5)
    assert over_horizon.violations == 0 and over_horizon.outcome.max() < 0
    assert shorter.violations >= 6
