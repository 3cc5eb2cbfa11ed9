"""The filtered closed loop, simulated for a batch of starts at once.

    policy → SafetyFilter.filter → actuator saturation → Euler step with the adversary's disturbance

:class:`ClosedLoop` rolls a batch out with given β and disturbance schedules; :func:`rollout`
is its public form (one rollout per start, e.g. to replay what the falsifier found), and
:mod:`filters.assurance.falsify` drives it with candidate sequences. The filter sees light env
cores that read rows of the batch, so a step's filter decision is one pass over the batch.

The closed loop treats the system's control as the protected agent's action (the envs of air3d,
three_vehicle and rocket_landing), as the default look-ahead filter does. The policy is
``"random"`` (uniform actions in the actuator box, one fixed draw per start and step: common
random numbers, so candidates of one start face the same policy), ``"zero"``, or a callable
``(states, params, t) → actions``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

import gymnasium as gym
import numpy as np

from filters.assurance.arguments import LoopInputs, check_loop_inputs, float_array
from filters.assurance.input_sets import action_box
from filters.assurance.outcome import ClosedLoopOutcome
from filters.guard.convention import safety_convention
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.systems.base import ControlAffineSystem

__all__ = [
    "ClosedLoop",
    "DisturbanceFn",
    "PolicyFn",
    "RolloutResult",
    "Simulation",
    "make_closed_loop",
    "optimal_policy",
    "rollout",
    "segment_of_step",
]

#: a policy callable: (states (B, n), params (B, p), time t in s) → actions (B, m)
PolicyFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
#: a disturbance callable: (states (B, n), params (B, p), time t in s) → disturbances (B, k)
DisturbanceFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
#: β per step: step → (B, p)
ParamsAt = Callable[[int], np.ndarray]
#: the disturbance per step: (step, states (B, n), β (B, p)) → (B, k), or None for none
DisturbanceAt = Callable[[int, np.ndarray, np.ndarray], np.ndarray | None]

#: the closed loop's value queries clamp β to the trained range and let V extrapolate beyond the
#: trained box (a closed loop leaves it), as the filter's own queries do
CLOSED_LOOP_QUERY = {"clamp_params": True, "outside_states": "extrapolate"}


# ----- light env cores for the filter ---------------------------------------------------------
class _CoreBatch:
    """The states and β of every rollout in a batch; the cores are views into it."""

    def __init__(self, states: np.ndarray, params: np.ndarray):
        self.states, self.params = states, params
        self.horizon: float | None = None


class _Core:
    """What :class:`SafetyFilter` needs of an env core, reading row ``index`` of a shared batch.

    Updating the batch's arrays updates every core at once: the per-step Python work does not
    loop over the batch (the filter's own stacking is its one pass).
    """

    __slots__ = ("_batch", "_index", "system", "action_space", "_nominal")
    safety_offset = 0.0
    action_is_control = True
    tube_is_unsafe = None
    reaction_margin = 0.0

    def __init__(self, batch: _CoreBatch, index: int, system: ControlAffineSystem, action_space: gym.spaces.Box):
        self._batch, self._index, self.system, self.action_space = batch, index, system, action_space
        self._nominal = np.array(system.nominal_params, dtype=np.float64)

    @property
    def safety_horizon(self) -> float | None:
        return self._batch.horizon

    @property
    def beta(self) -> np.ndarray:
        return self._batch.params[self._index]

    def safety_state(self) -> np.ndarray:
        return self._batch.states[self._index]

    def nominal_params(self) -> np.ndarray:
        return self._nominal.copy()


# ----- the closed loop --------------------------------------------------------------------------
class Simulation(NamedTuple):
    """What :meth:`ClosedLoop.simulate` returns for a batch of B rollouts."""

    #: the closed-loop outcome per rollout (B,), :class:`~filters.assurance.outcome.ClosedLoopOutcome`
    outcome: np.ndarray
    #: the disturbances applied (B, steps, k); None for a system without disturbance
    disturbances: np.ndarray | None
    #: β per step (B, steps, p), where recorded
    betas: np.ndarray | None
    #: l (the constraint carried in) at t = 0 and after every step (B, steps + 1), where recorded
    target_history: np.ndarray | None


@dataclass
class ClosedLoop:
    """Everything one simulation of the filtered closed loop needs (fixed across the falsifier's rounds).

    ``certified_moves_only``: a β change is refused (β stays) where it would leave the state on
    the uncertified side at the new β (:meth:`keep_certified_moves`).
    """

    vf: ValueFunction
    system: ControlAffineSystem
    safety_filter: SafetyFilter | None
    action_space: gym.spaces.Box
    policy: str | PolicyFn
    steps: int
    dt: float
    horizon_s: float
    countdown: bool
    certified_moves_only: bool = False

    def tau(self, step: int) -> float | None:
        """The time-to-go at which the filter (and d*) query V at ``step``."""
        if not self.countdown:
            return None
        return min(max(self.horizon_s - step * self.dt, 0.0), self.vf.horizon)

    def policy_noise(self, indices: np.ndarray, seed: int) -> np.ndarray | None:
        """The random policy's actions (len(indices), steps, m): one fixed draw per start (by its index)."""
        if self.policy != "random":
            return None
        low, high = self.action_space.low.astype(np.float64), self.action_space.high.astype(np.float64)
        out = np.empty((len(indices), self.steps, len(low)))
        for row, index in enumerate(indices):
            out[row] = np.random.default_rng([seed, 1, int(index)]).uniform(low, high, (self.steps, len(low)))
        return out

    def simulate(
        self,
        states: np.ndarray,
        params_at: ParamsAt,
        disturbance_at: DisturbanceAt,
        noise: np.ndarray | None,
        noise_rows: np.ndarray | None = None,
        record_betas: bool = True,
        record_targets: bool = False,
    ) -> Simulation:
        """Roll the batch (B, n) out for ``steps`` steps. ``noise`` holds the random policy's actions
        per start, (starts, steps, m); ``noise_rows`` maps batch rows to its starts (None: one each)."""
        system, safety_filter = self.system, self.safety_filter
        count = len(states)
        x = system.wrap_state(np.array(states, dtype=np.float64))
        batch = _CoreBatch(x, params_at(0))
        cores = [_Core(batch, i, system, self.action_space) for i in range(count)] if safety_filter is not None else []
        disturbances = np.zeros((count, self.steps, system.disturbance_dim)) if system.has_disturbance else None
        betas = np.empty((count, self.steps, system.param_dim)) if record_betas else None
        target_history = np.empty((count, self.steps + 1)) if record_targets else None
        outcome = ClosedLoopOutcome(system)
        previous_beta = None
        for step in range(self.steps + 1):
            beta = params_at(step)
            if self.certified_moves_only and previous_beta is not None:
                beta = self.keep_certified_moves(x, beta, previous_beta, step)
            previous_beta = beta
            target = outcome.observe(x, beta)
            if target_history is not None:
                target_history[:, step] = target
            if step == self.steps:
                break
            actions = self._policy_actions(step, x, beta, noise, noise_rows, count)
            if safety_filter is not None:  # the filter reads the state as the envs present it (system.canonical_state)
                batch.states, batch.params, batch.horizon = system.canonical_state(x), beta, self.tau(step)
                actions, _ = safety_filter.filter(cores, actions)
            control = np.asarray(system.control_set.project(np.asarray(actions, np.float64), x, beta), np.float64)
            disturbance = disturbance_at(step, x, beta)
            if disturbance is not None:
                disturbance = np.asarray(system.disturbance_set.project(disturbance, x, beta), dtype=np.float64)
                disturbances[:, step] = disturbance
            if betas is not None:
                betas[:, step] = beta
            x = np.asarray(system.euler_step(x, control, disturbance, beta, self.dt), dtype=np.float64)
        return Simulation(outcome.lowest, disturbances, betas, target_history)

    def margins_as_filtered(self, states: np.ndarray, params: np.ndarray, step: int) -> tuple[np.ndarray, float]:
        """sign · (V − offset) at ``states`` as the filter reads them (system.canonical_state, the
        filter's τ at ``step``), and the level a margin must exceed to count as certified: the
        filter's threshold, or the model's certified level when no filter runs."""
        canonical = self.system.canonical_state(np.asarray(states, dtype=np.float64))
        values = self.vf.with_options(**CLOSED_LOOP_QUERY).value(canonical, params, horizon=self.tau(step))
        if self.safety_filter is None:
            convention = safety_convention(self.vf)
            return convention.margins(values), convention.threshold
        return self.safety_filter.convention.margins(values), self.safety_filter.threshold

    def start_margins(self, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, float | None]:
        """The starts' margins as the filter reads them, and its threshold (None: no filter)."""
        margins, threshold = self.margins_as_filtered(states, params, 0)
        return margins, (None if self.safety_filter is None else threshold)

    def keep_certified_moves(self, x: np.ndarray, beta: np.ndarray, previous: np.ndarray, step: int) -> np.ndarray:
        """β where its change keeps the state certified (margin above the threshold of
        :meth:`margins_as_filtered`) at the new β, else the previous β: an adversary that may move β
        only in ways a filter can still answer."""
        changed = np.flatnonzero(np.any(beta != previous, axis=1))
        if not changed.size:
            return beta
        margins, threshold = self.margins_as_filtered(x[changed], beta[changed], step)
        certified = margins > threshold
        beta = np.array(beta, dtype=np.float64)
        beta[changed[~certified]] = previous[changed[~certified]]
        return beta

    def _policy_actions(
        self,
        step: int,
        x: np.ndarray,
        beta: np.ndarray,
        noise: np.ndarray | None,
        noise_rows: np.ndarray | None,
        count: int,
    ) -> np.ndarray:
        m = self.system.control_dim
        if noise is not None:
            return noise[:, step] if noise_rows is None else noise[noise_rows, step]
        if self.policy == "zero":
            return np.zeros((count, m))
        actions = np.asarray(self.policy(x.copy(), beta.copy(), step * self.dt), dtype=np.float64)
        if actions.size != count * m:
            raise ValueError(f"policy must return actions of shape ({count}, {m}), got {actions.shape}")
        return actions.reshape(count, m)

    def model_disturbance(self, step: int, x: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """d*(∇V) of the model at the filter's time-to-go: the model's own adversary."""
        x = self.system.canonical_state(x)
        _, gradient = self.vf.with_options(**CLOSED_LOOP_QUERY).value_and_gradient(x, beta, horizon=self.tau(step))
        return np.asarray(self.system.optimal_disturbance(x, gradient, beta), dtype=np.float64)


def make_closed_loop(
    vf: ValueFunction,
    policy: Any,
    filter: SafetyFilter | Literal["default"] | None,  # noqa: A002  (the public name: filter=None turns it off)
    filter_kwargs: dict[str, Any] | None,
    horizon_s: float,
    dt: float,
    steps: int,
    countdown: bool | None,
    certified_moves_only: bool = False,
) -> ClosedLoop:
    """The closed loop of ``vf``'s system under ``policy`` and ``filter``, with the arguments checked."""
    system = vf.system
    if not (callable(policy) or policy in ("random", "zero")):
        raise ValueError(f"policy must be 'random', 'zero' or a callable (states, params, t) → actions, got {policy!r}")
    if countdown is None:
        countdown = system.problem == "reach"  # as the rocket env: reachable *by the deadline*
    action_space = action_box(system)
    if filter is None:
        if filter_kwargs:
            raise ValueError("filter_kwargs need a filter: filter=None switches it off")
        safety_filter = None
    elif isinstance(filter, str) and filter == "default":
        safety_filter = SafetyFilter(vf, **(filter_kwargs or {}))
    elif isinstance(filter, SafetyFilter):
        if filter_kwargs:
            raise ValueError("pass filter_kwargs or a built SafetyFilter, not both")
        safety_filter = filter
    else:
        raise ValueError(f"filter must be 'default', a SafetyFilter or None (off), got {filter!r}")
    loop = ClosedLoop(
        vf, system, safety_filter, action_space, policy, steps, dt, horizon_s, bool(countdown), certified_moves_only
    )
    if safety_filter is not None:
        probe = _CoreBatch(np.zeros((1, system.state_dim)), np.array([system.nominal_params], dtype=np.float64))
        safety_filter.check_env(_Core(probe, 0, system, action_space))
    return loop


def segment_of_step(segments: int, steps: int) -> np.ndarray:
    """Step → segment index (steps + 1,) for ``segments`` equal pieces of ``steps`` steps."""
    return np.minimum((np.arange(steps + 1) * segments) // steps, segments - 1)


# ----- one rollout per start --------------------------------------------------------------------
@dataclass
class RolloutResult:
    """One closed-loop rollout per start: outcome (N,), l along the way (N, steps + 1), inputs applied."""

    outcome: np.ndarray
    targets: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray


def rollout(
    vf: ValueFunction,
    starts: Any,
    params: Any,
    disturbance: np.ndarray | DisturbanceFn | Literal["model"] | None = None,
    *,
    horizon_s: float,
    dt: float,
    betas: np.ndarray | None = None,
    policy: Literal["random", "zero"] | PolicyFn = "zero",
    filter: SafetyFilter | Literal["default"] | None = "default",  # noqa: A002
    filter_kwargs: dict[str, Any] | None = None,
    countdown: bool | None = None,
    seed: int = 0,
) -> RolloutResult:
    """Simulate the filtered closed loop once per start, with a given adversary.

    ``disturbance``: None (zero), ``"model"`` (d*(∇V) feedback), a callable ``(states, params,
    t) → (N, k)``, or values (N, L, k) held piecewise constant over L equal segments (L = steps:
    per step). ``betas`` (N, L, p) likewise schedules β (None: constant ``params``). Used to
    replay what :func:`filters.assurance.falsify.falsify` found and to check it against closed forms.
    """
    inputs = check_loop_inputs(vf, starts, params, horizon_s, dt)
    loop = make_closed_loop(vf, policy, filter, filter_kwargs, inputs.horizon_s, inputs.dt, inputs.steps, countdown)
    params_at = _scheduled_params(vf.system, inputs, betas)
    disturbance_at = _given_disturbance(loop, inputs, disturbance)
    noise = loop.policy_noise(np.arange(len(inputs.states)), seed)
    simulated = loop.simulate(inputs.states, params_at, disturbance_at, noise, record_targets=True)
    return RolloutResult(simulated.outcome, simulated.target_history, simulated.disturbances, simulated.betas)


def _scheduled_params(system: ControlAffineSystem, inputs: LoopInputs, betas: np.ndarray | None) -> ParamsAt:
    """β per step: the starts' β throughout, or the schedule ``betas`` (N, L, p) held over L equal segments."""
    start_params, count = inputs.params, len(inputs.states)
    if betas is None:
        return lambda step: start_params
    schedule = float_array("betas", betas)
    if schedule.ndim != 3 or schedule.shape[0] != count or schedule.shape[2] != system.param_dim:
        raise ValueError(f"betas must have shape ({count}, L, {system.param_dim}), got {schedule.shape}")
    schedule = np.clip(schedule, system.param_low, system.param_high)
    segment = segment_of_step(schedule.shape[1], inputs.steps)
    return lambda step: np.ascontiguousarray(schedule[:, segment[step]])


def _given_disturbance(loop: ClosedLoop, inputs: LoopInputs, disturbance: Any) -> DisturbanceAt:
    """The disturbance per step that :func:`rollout`'s ``disturbance`` argument describes."""
    system, count, dt = loop.system, len(inputs.states), inputs.dt
    if disturbance is not None and not system.has_disturbance:
        raise ValueError(f"{system.name} has no disturbance: pass disturbance=None")
    if disturbance is None:
        return lambda step, x, beta: None
    if isinstance(disturbance, str):
        if disturbance != "model":
            raise ValueError(f"disturbance must be None, 'model', a callable or an array, got {disturbance!r}")
        return loop.model_disturbance
    if callable(disturbance):
        return lambda step, x, beta: np.asarray(disturbance(x.copy(), beta.copy(), step * dt), np.float64)
    values = float_array("disturbance", disturbance)
    k = system.disturbance_dim
    if values.ndim != 3 or values.shape[0] != count or values.shape[2] != k:
        raise ValueError(f"disturbance must have shape ({count}, L, {k}), got {values.shape}")
    segment = segment_of_step(values.shape[1], inputs.steps)
    return lambda step, x, beta: values[:, segment[step]]


def optimal_policy(vf: ValueFunction, horizon: float | None = None) -> PolicyFn:
    """The model's own optimal control u*(∇V) as a policy: a strong protected agent, e.g. to falsify the
    model's verdict itself with the filter off."""

    def policy(states: np.ndarray, params: np.ndarray, t: float) -> np.ndarray:
        return vf.with_options(**CLOSED_LOOP_QUERY).optimal_control(states, params, horizon=horizon)

    return policy
