"""The generic Hamiltonian and optimal inputs, derived from each system description."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from safe_envs import get_system, scenario_names
from safe_envs.systems.human_robot import arc_half_width, update_belief, von_mises_density


def random_batch(system, count, seed=0):
    rng = np.random.default_rng(seed)
    state = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    costate = rng.normal(size=(count, system.state_dim)) * rng.uniform(0.1, 3.0, (count, 1))
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float64)
    return as_t(state), as_t(costate), as_t(params)


def test_air3d_hamiltonian_equals_paper_closed_form():
    system = get_system("air3d")
    x, p, beta = random_batch(system, 2000)
    x1, x2, x3 = x.T
    p1, p2, p3 = p.T
    ve = vp = 0.75
    closed = (
        p1 * (-ve + vp * torch.cos(x3))
        + p2 * vp * torch.sin(x3)
        + (4 + beta[:, 0]) * torch.abs(p1 * x2 - p2 * x1 - p3)
        - 3 * torch.abs(p3)
    )
    torch.testing.assert_close(system.hamiltonian(x, p, beta), closed, rtol=1e-12, atol=1e-12)
    u = system.optimal_control(x, p, beta)[:, 0]
    d = system.optimal_disturbance(x, p, beta)[:, 0]
    torch.testing.assert_close(u, (4 + beta[:, 0]) * torch.sign(p1 * x2 - p2 * x1 - p3))
    torch.testing.assert_close(d, -3 * torch.sign(p3))


def brute_force_hamiltonian(system, x, p, beta, samples=2000):
    """max_u min_d (avoid) or min_u max_d (reach) of ⟨p, f⟩ over dense input samples."""
    controls = system.control_set.sample_dense(samples, x, beta)  # (N, K, m)
    n_ctrl = controls.shape[1]
    if system.has_disturbance:
        disturbances = system.disturbance_set.sample_dense(64, x, beta)  # (N, J, k)
    else:
        disturbances = torch.zeros(x.shape[0], 1, 1, dtype=x.dtype)
    n_dist = disturbances.shape[1]
    u = controls[:, :, None, :].expand(-1, -1, n_dist, -1)
    d = disturbances[:, None, :, :].expand(-1, n_ctrl, -1, -1)
    xs = x[:, None, None, :].expand(-1, n_ctrl, n_dist, -1)
    bs = beta[:, None, None, :].expand(-1, n_ctrl, n_dist, -1)
    rates = system.dynamics(xs, u, d if system.has_disturbance else None, bs)
    inner = torch.sum(p[:, None, None, :] * rates, dim=-1)  # (N, K, J)
    if system.problem == "avoid":
        return inner.min(dim=2).values.max(dim=1).values
    return inner.max(dim=2).values.min(dim=1).values


@pytest.mark.parametrize("name", scenario_names())
def test_generic_hamiltonian_matches_brute_force(name):
    system = get_system(name)
    x, p, beta = random_batch(system, 64, seed=1)
    generic = system.hamiltonian(x, p, beta)
    brute = brute_force_hamiltonian(system, x, p, beta)
    scale = torch.linalg.vector_norm(p, dim=-1) * system.max_rate_magnitudes(x, beta).norm(dim=-1)
    # Dense sampling can only fall short of the true optimum of the control's side...
    gap = (generic - brute) * (1.0 if system.problem == "avoid" else -1.0)
    assert torch.all(gap >= -1e-9 * scale), "a sampled input beat the closed-form optimum"
    # ...and only by the sampling resolution.
    assert torch.all(gap <= 5e-3 * scale)


@pytest.mark.parametrize("name", scenario_names())
def test_optimal_inputs_lie_in_their_sets_and_attain_the_hamiltonian(name):
    system = get_system(name)
    x, p, beta = random_batch(system, 500, seed=2)
    u = system.optimal_control(x, p, beta)
    torch.testing.assert_close(system.control_set.project(u, x, beta), u)
    d = system.optimal_disturbance(x, p, beta) if system.has_disturbance else None
    if d is not None:
        torch.testing.assert_close(system.disturbance_set.project(d, x, beta), d)
    attained = torch.sum(p * system.dynamics(x, u, d, beta), dim=-1)
    torch.testing.assert_close(attained, system.hamiltonian(x, p, beta))


@pytest.mark.parametrize("name", scenario_names())
def test_description_works_with_numpy_as_with_torch(name):
    system = get_system(name)
    x, p, beta = random_batch(system, 50, seed=3)
    np.testing.assert_allclose(
        system.hamiltonian(x.numpy(), p.numpy(), beta.numpy()), system.hamiltonian(x, p, beta).numpy(), atol=1e-12
    )
    np.testing.assert_allclose(system.target(x.numpy(), beta.numpy()), system.target(x, beta).numpy(), atol=1e-12)


def test_air3d_control_authority_follows_beta():
    system = get_system("air3d")
    state = torch.zeros(3, 3, dtype=torch.float64)
    beta = torch.tensor([[-1.5], [0.0], [1.5]], dtype=torch.float64)
    raw = torch.full((3, 1), 10.0, dtype=torch.float64)
    saturated = system.control_set.project(raw, state, beta)[:, 0]
    torch.testing.assert_close(saturated, torch.tensor([2.5, 4.0, 5.5], dtype=torch.float64))


def test_rocket_target_is_negative_exactly_on_the_pad():
    system = get_system("rocket_landing")
    state = torch.zeros(4, 6, dtype=torch.float64)
    state[:, 0] = torch.tensor([5.0, 5.0, 25.0, 5.0])
    state[:, 1] = torch.tensor([10.0, 30.0, 10.0, 19.0])
    beta = torch.tensor([[0.0], [0.0], [0.0], [-14.0]], dtype=torch.float64)
    inside = system.target(state, beta) <= 0
    assert inside.tolist() == [True, False, False, True]


def test_three_vehicle_radii_and_target():
    system = get_system("three_vehicle")
    state = torch.zeros(1, 9, dtype=torch.float64)
    state[0, [0, 3, 6]] = torch.tensor([0.0, 1.0, -1.0], dtype=torch.float64)  # e1 at 0, e2 at 1, p at −1
    beta = torch.tensor([[1.0, -1.0, 0.0]], dtype=torch.float64)  # R = 0.5, 0.125, 0.3125
    # distances: e1–e2 = 1, e1–p = 1, e2–p = 2 → margins 0.5, 0.875, 1.6875
    torch.testing.assert_close(system.target(state, beta), torch.tensor([0.5], dtype=torch.float64))


def test_human_arc_holds_95_percent_of_the_mixture():
    offsets = np.linspace(-math.pi, math.pi, 200_001)
    for belief in (0.0, 0.3, 1.0):
        width = float(arc_half_width(np.array([belief]))[0])
        density = belief * von_mises_density(offsets, 10.0) + (1 - belief) * von_mises_density(offsets, 0.1)
        inside = np.abs(offsets) <= width
        mass = (
            np.trapezoid(density * inside, offsets) if hasattr(np, "trapezoid") else np.trapz(density * inside, offsets)
        )
        assert mass == pytest.approx(0.95, abs=2e-3)
    widths = arc_half_width(np.linspace(0, 1, 11))
    assert np.all(np.diff(widths) < 0), "more confidence must narrow the predicted headings"


@pytest.mark.parametrize("name", scenario_names())
def test_params_from_network_inverts_what_the_network_reads(name):
    """Training samples β evenly over network_params and maps back: the round trip is the identity
    (numpy and torch), and the human's belief comes back from its arc width however flat w(b) is."""
    system = get_system(name)
    rng = np.random.default_rng(1)
    params = rng.uniform(system.beta_low, system.beta_high, (2000, system.beta_dim))
    for array in (params, torch.as_tensor(params)):
        for encoding in system.network_encodings:  # every encoding starts with the "system" features
            back = system.params_from_network(system.network_params(array, encoding))
            np.testing.assert_allclose(np.asarray(back), params, atol=1e-9)
    if name == "human_robot":
        widths = np.linspace(*system.network_param_bounds[2], 7)
        beliefs = system.params_from_network(np.c_[np.zeros((7, 2)), widths])[:, 2]
        assert np.all(np.diff(beliefs) < 0) and beliefs[0] == pytest.approx(1) and beliefs[-1] == pytest.approx(0)
        np.testing.assert_allclose(arc_half_width(beliefs), widths, atol=1e-9)


def test_a_system_reading_beta_its_own_way_must_say_how_to_invert_it():
    air3d = type(get_system("air3d"))

    class Squared(air3d):
        def network_params(self, params):
            return params**2

    with pytest.raises(NotImplementedError, match="params_from_network"):
        Squared().params_from_network(np.zeros((1, 1)))


def test_belief_update_drops_when_the_human_turns_away_from_its_goal():
    belief = 0.9
    for _ in range(3):
        belief = update_belief(belief, observed_heading=1.2, goal_heading=0.0)
    assert belief < 0.1
    # Straight at the goal: posterior odds = prior odds × likelihood ratio of the two densities.
    ratio = von_mises_density(np.array(0.0), 10.0) / von_mises_density(np.array(0.0), 0.1)
    assert update_belief(0.5, observed_heading=0.0, goal_heading=0.0) == pytest.approx(ratio / (1 + ratio))


def test_ball_hamiltonian_has_finite_gradients_where_the_costate_misses_the_inputs():
    # at τ = 0 the value is l, which ignores the rocket's velocities: Gᵀ∇V = 0 there, and a plain
    # sqrt(Σv²) in the ball's support function would back-propagate NaN into the trainer
    system = get_system("rocket_landing")
    state = torch.tensor([[10.0, 50.0, 0.1, 0.0, -5.0, 0.0]])
    params = torch.tensor([[0.0]])
    costate = torch.tensor([[0.2, -0.1, 0.0, 0.0, 0.0, 0.0]], requires_grad=True)
    hamiltonian = system.hamiltonian(state, costate, params)
    (gradient,) = torch.autograd.grad(hamiltonian.sum(), costate)
    assert torch.isfinite(gradient).all()
    # away from zero it is still the support function: H = ⟨p, f0⟩ + 250 ‖Gᵀp‖ for a minimising control
    costate = torch.tensor([[0.2, -0.1, 0.0, 0.3, 0.4, 0.0]])
    drift = system.drift(state, params)
    expected = (costate * drift).sum() - 250.0 * torch.linalg.vector_norm(
        costate[0] @ system.control_matrix(state, params)[0]
    )
    assert system.hamiltonian(state, costate, params).item() == pytest.approx(expected.item(), rel=1e-5)


def test_reach_avoid_terminal_value_and_residual_follow_the_constraint():
    """V(x, 0) = max(l, g); the residual is min(max(∂V/∂τ − H, V − l), V − g)."""
    from filters.training import TrainConfig, Trainer, hji_residual

    plain, grounded = (
        dataclasses.replace(get_system("rocket_landing"), ground_avoidance=False),
        get_system("rocket_landing"),  # the shipped problem is reach-avoid
    )
    assert not plain.has_constraint and grounded.has_constraint
    assert grounded.state_low[1] == -20.0 and plain.state_low[1] == 10.0
    # over the pad, 5 m under the ground: in the pad's target set, but behind the constraint
    under = torch.tensor([[0.0, -5.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64)
    pad = torch.zeros(1, 1, dtype=torch.float64)
    assert plain.terminal_value(under, pad).item() < 0 < grounded.terminal_value(under, pad).item()
    assert grounded.terminal_value(under, pad).item() == pytest.approx(5.0 * grounded.ground_scale)
    trainer = Trainer(
        TrainConfig(
            "rocket_landing",
            hidden_width=16,
            hidden_layers=2,
            steps=5,
            batch_size=64,
            system_constants={"ground_avoidance": True},
        ),
        "unused",
    )
    assert trainer.system.has_constraint
    with torch.no_grad():
        trainer.network.output.weight.zero_()
        trainer.network.output.bias.zero_()
    state = under.float().repeat(2, 1)
    residual, value = hji_residual(trainer.network, state, torch.tensor([0.0, 0.5]), pad.float().repeat(2, 1))
    # V = max(l, g) = g here: V − g = 0 and V − l > 0, so the residual vanishes
    torch.testing.assert_close(value, torch.full((2,), 5.0 * grounded.ground_scale), atol=1e-6, rtol=0)
    torch.testing.assert_close(residual.detach(), torch.zeros(2), atol=1e-6, rtol=0)


def test_reach_avoid_rollouts_fail_once_the_constraint_is_touched():
    """A rocket falling fast towards the pad region reaches it underground: a reach success, a
    reach-avoid failure."""
    from filters.assurance.verify import rollout_min_target
    from filters.model.network import ValueNetwork
    from filters.model.value_function import ValueFunction

    start = np.array([[60.0, 15.0, 0.0, -40.0, -200.0, 0.0]])  # 40 m beside the pad, 15 m up, falling at 200 m/s
    outcomes = []
    for avoid_ground in (False, True):
        system = dataclasses.replace(get_system("rocket_landing"), ground_avoidance=avoid_ground)
        torch.manual_seed(0)
        network = ValueNetwork(system, hidden_width=8, hidden_layers=1)
        with torch.no_grad():
            network.output.weight.zero_()
            network.output.bias.zero_()
        outcomes.append(rollout_min_target(ValueFunction(network, {}), start, np.zeros((1, 1)), dt=0.005)[0])
    plain, grounded = outcomes
    assert plain <= 0, "without the ground the pad region is reached (underground)"
    assert grounded > 0, "with the ground as a constraint that rollout fails"


def test_the_lean_numpy_namespace_computes_what_array_api_compat_does():
    """The namespace the descriptions get for numpy inputs swaps in faster stack and clip: the
    same arrays for every axis and shape, the same errors, NaN kept by clip."""
    import array_api_compat.numpy as compat

    from safe_envs.systems.xp import array_namespace

    xp = array_namespace(np.zeros(2))
    rng = np.random.default_rng(0)
    for shape in [(), (1,), (5,), (4, 3), (2, 3, 4)]:
        arrays = [rng.normal(size=shape) for _ in range(3)]
        for axis in range(-len(shape) - 1, len(shape) + 1):
            assert np.array_equal(xp.stack(arrays, axis=axis), compat.stack(arrays, axis=axis))
    assert np.array_equal(xp.stack([np.ones(2), np.zeros(2, int)], -1), np.stack([np.ones(2), np.zeros(2, int)], -1))
    with pytest.raises(ValueError, match="same shape"):
        xp.stack([np.ones(2), np.ones(3)], axis=-1)
    with pytest.raises(np.exceptions.AxisError):
        xp.stack([np.ones(2), np.ones(2)], axis=3)
    values = np.array([-2.0, 0.5, np.nan, 3.0])
    for low, high in [(0.0, 1.0), (0.0, None), (None, 1.0), (np.zeros(4), np.full(4, 2.0))]:
        np.testing.assert_array_equal(xp.clip(values, low, high), compat.clip(values, low, high))


@pytest.mark.parametrize("name", scenario_names())
def test_euler_step_moves_by_dt_times_the_dynamics_and_wraps_the_angles(name):
    system = get_system(name)
    rng = np.random.default_rng(3)
    states = rng.uniform(system.state_low, system.state_high, (50, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (50, system.beta_dim))
    controls = np.stack(
        [
            system.control_set.project(rng.normal(size=system.control_dim) * 5, s, p)
            for s, p in zip(states, params, strict=True)
        ]
    )
    disturbances = None
    if system.has_disturbance:
        disturbances = np.stack(
            [
                system.disturbance_set.project(rng.normal(size=system.disturbance_dim) * 5, s, p)
                for s, p in zip(states, params, strict=True)
            ]
        )
    dt = 0.3  # long enough that angles leave [−π, π)
    stepped = system.euler_step(states, controls, disturbances, params, dt)
    moved = states + dt * system.dynamics(states, controls, disturbances, params)
    periodic = list(system.periodic_dims)
    other = [i for i in range(system.state_dim) if i not in periodic]
    np.testing.assert_array_equal(stepped[:, other], moved[:, other])
    if periodic:
        assert np.all((stepped[:, periodic] >= -math.pi) & (stepped[:, periodic] < math.pi))
        turns = (moved[:, periodic] - stepped[:, periodic]) / (2 * math.pi)
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)  # the same angle, wrapped
