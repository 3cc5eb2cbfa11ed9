"""Search-based falsification of a filtered closed loop: adversarial disturbances and β schedules.

A certificate (``filters.assurance.verify``) bounds how often the model's own optimal play contradicts its
verdict; it says nothing about a filtered loop driven by a policy that knows nothing of safety
against an adversary that is *not* the model's d*. The falsifier searches for such adversaries:
from states the model accepts, it simulates the closed loop

    policy → SafetyFilter.filter → actuator saturation → Euler step with the candidate disturbance

batched over (starts × candidate sequences), and looks for the disturbance sequences (and, with
``vary_beta``, the β schedules within the parameter bounds) that bring it closest to failure.

- A candidate is piecewise constant over ``segments`` equal pieces of the horizon; its values
  live in unit coordinates z ∈ [0, 1]^k mapped onto the input set at the current (x, β) (a box:
  low + z (high − low)), so a state- or β-dependent set is respected at every step. With
  ``vary_beta`` the first segment keeps the start's β (the start is the one the model certified)
  and the others pick β anywhere in the trained box.
- The outcome of a rollout is min over time of l(x(t); β(t)) (for reach-avoid problems
  min_t max(l, max_{s ≤ t} g), see :func:`filters.assurance.verify.rollout_min_target`). Failure: outcome
  ≤ 0 for avoid problems (the unsafe set was entered), outcome > 0 for reach problems (the goal
  was missed). The attacker minimises ``sign · outcome`` (sign +1 avoid, −1 reach).
- ``method="random"``: one round of ``samples`` sequences per start (random shooting).
  ``method="cem"``: ``iterations`` rounds; after each, a diagonal Gaussian per start over the
  piecewise-constant values (clipped to the set) is refitted to the elite fraction of the lowest
  outcomes (this round's and the elites kept from before). Its first round is random shooting's
  round with the same seed, so CEM's worst case is never worse for the attacker than random
  shooting's with the same ``samples`` and ``seed``.
- The first round includes, per start, the model's own adversary d*(∇V) as a feedback (where the
  system has a disturbance), constant extreme sequences, and random ones whose values are
  uniform or at the box's extremes (bang-bang play is often the worst for affine dynamics).
- The policy is ``"random"`` (uniform actions in the actuator box, one fixed draw per start and
  step: common random numbers, so candidates of one start face the same policy and the search
  optimises a deterministic function), ``"zero"``, or a callable ``(states, params, t) →
  actions``. The closed loop treats the system's control as the protected agent's action (the
  envs of air3d, three_vehicle and rocket_landing), as the default look-ahead filter does.

Memory stays bounded: starts are processed in chunks of at most ``chunk_rows`` rollouts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from filters.assurance.statistics import wilson_interval
from filters.guard.convention import rollout_contradicts, safety_convention
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction, _float_array
from safe_envs.systems.base import ControlAffineSystem
from safe_envs.systems.sets import Ball, Box, InputSet

__all__ = ["FalsificationResult", "RolloutResult", "falsify", "optimal_policy", "rollout"]

#: a policy callable: (states (B, n), params (B, p), time t in s) → actions (B, m)
PolicyFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
#: a disturbance callable: (states (B, n), params (B, p), time t in s) → disturbances (B, k)
DisturbanceFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]

#: the smallest standard deviation (unit coordinates) a CEM refit keeps, so the search goes on exploring
MIN_STD = 0.05
#: the most float64 numbers the per-step records of one chunk hold (64 MB): chunks shrink for long horizons
RECORD_LIMIT = 8_000_000


#: query options that let V extrapolate beyond the trained box: a closed loop leaves it, as the
#: filter's own queries allow
BEYOND_BOX = {"outside_states": "extrapolate"}


# ----- input sets in unit coordinates ---------------------------------------------------------
class _UnitMap:
    """Maps unit coordinates z ∈ [0, 1]^dim onto an input set at (x, β), and back.

    Box: low + z (high − low). Ball: centre + radius · v / max(1, ‖v‖) with v = 2z − 1 (the
    square's corners land on the circle, so extremes are reachable).
    """

    def __init__(self, input_set: InputSet, name: str):
        if not isinstance(input_set, (Box, Ball)):
            raise NotImplementedError(f"falsify searches over box and ball {name} sets, not {type(input_set).__name__}")
        self.set = input_set
        self.dim = int(input_set.dim)

    def to_set(self, z: np.ndarray, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        if isinstance(self.set, Box):
            low = np.asarray(self.set.low(states, params), dtype=np.float64)
            high = np.asarray(self.set.high(states, params), dtype=np.float64)
            return low + z * (high - low)
        center = np.asarray(self.set._center(states, params, z), dtype=np.float64)
        radius = np.asarray(self.set.radius(states, params), dtype=np.float64)
        v = 2.0 * z - 1.0
        return center + radius * v / np.maximum(1.0, np.linalg.norm(v, axis=-1, keepdims=True))

    def to_unit(self, values: np.ndarray, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        if isinstance(self.set, Box):
            low = np.asarray(self.set.low(states, params), dtype=np.float64)
            high = np.asarray(self.set.high(states, params), dtype=np.float64)
            width = high - low
            return np.clip(np.where(width > 0, (values - low) / np.where(width > 0, width, 1.0), 0.5), 0.0, 1.0)
        center = np.asarray(self.set._center(states, params, values), dtype=np.float64)
        radius = np.asarray(self.set.radius(states, params), dtype=np.float64)
        return np.clip(((values - center) / np.where(radius > 0, radius, 1.0) + 1.0) / 2.0, 0.0, 1.0)


def _action_box(system: ControlAffineSystem) -> gym.spaces.Box:
    """The actuator box: the control set's extent over the parameter box (as the envs' action spaces)."""
    rng = np.random.default_rng(0)
    p = system.param_dim
    corners = np.array(np.meshgrid(*[[0.0, 1.0]] * p, indexing="ij")).reshape(p, -1).T if p <= 6 else np.zeros((0, p))
    unit = np.concatenate([corners, rng.uniform(0.0, 1.0, (64, p))])
    params = system.param_low + unit * (system.param_high - system.param_low)
    states = rng.uniform(system.state_low, system.state_high, (len(params), system.state_dim))
    points = np.asarray(system.control_set.sample_dense(16, states, params), dtype=np.float64)
    low, high = points.reshape(-1, system.control_dim).min(axis=0), points.reshape(-1, system.control_dim).max(axis=0)
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


# ----- lightweight env cores for the filter ---------------------------------------------------
class _Batch:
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

    def __init__(self, batch: _Batch, index: int, system: ControlAffineSystem, action_space: gym.spaces.Box):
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
@dataclass
class _Loop:
    """Everything one simulation of the filtered closed loop needs (fixed across rounds)."""

    vf: ValueFunction
    system: ControlAffineSystem
    safety_filter: SafetyFilter | None
    action_space: gym.spaces.Box
    policy: str | PolicyFn
    steps: int
    dt: float
    horizon_s: float
    countdown: bool
    recoverable_only: bool = False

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
        params_at: Callable[[int], np.ndarray],
        disturbance_at: Callable[[int, np.ndarray, np.ndarray], np.ndarray | None],
        noise: np.ndarray | None,
        noise_rows: np.ndarray | None = None,
        record_betas: bool = True,
        record: bool = False,
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Roll the batch out; (outcome (B,), disturbances (B, steps, k) or None, β (B, steps, p) if
        ``record_betas``, l along the way (B, steps + 1) if ``record``). ``noise`` holds the random
        policy's actions per start, (starts, steps, m); ``noise_rows`` maps batch rows to its starts."""
        system, sf = self.system, self.safety_filter
        count = len(states)
        x = system.wrap_state(np.array(states, dtype=np.float64))
        batch = _Batch(x, params_at(0))
        cores = [_Core(batch, i, system, self.action_space) for i in range(count)] if sf is not None else []
        disturbances = np.zeros((count, self.steps, system.disturbance_dim)) if system.has_disturbance else None
        betas = np.empty((count, self.steps, system.param_dim)) if record_betas else None
        targets = np.empty((count, self.steps + 1)) if record else None
        worst_constraint = None
        outcome = np.full(count, np.inf)
        previous_beta = None
        for step in range(self.steps + 1):
            beta = params_at(step)
            if self.recoverable_only and previous_beta is not None:
                beta = self._recoverable(x, beta, previous_beta, step)
            previous_beta = beta
            l_now = np.asarray(system.target(x, beta), dtype=np.float64)
            if system.has_constraint:
                g_now = np.asarray(system.constraint(x, beta), dtype=np.float64)
                worst_constraint = g_now if worst_constraint is None else np.maximum(worst_constraint, g_now)
                l_now = np.maximum(l_now, worst_constraint)
            np.minimum(outcome, l_now, out=outcome)
            if record:
                targets[:, step] = l_now
            if step == self.steps:
                break
            actions = self._policy_actions(step, x, beta, noise, noise_rows, count)
            if sf is not None:  # the filter reads the state as the envs present it (system.canonical_state)
                batch.states, batch.params, batch.horizon = system.canonical_state(x), beta, self.tau(step)
                actions, _ = sf.filter(cores, actions)
            control = np.asarray(system.control_set.project(np.asarray(actions, np.float64), x, beta), np.float64)
            d = disturbance_at(step, x, beta)
            if d is not None:
                d = np.asarray(system.disturbance_set.project(d, x, beta), dtype=np.float64)
                disturbances[:, step] = d
            if betas is not None:
                betas[:, step] = beta
            x = system.wrap_state(x + self.dt * np.asarray(system.dynamics(x, control, d, beta), dtype=np.float64))
        return outcome, disturbances, betas, targets

    def margins_as_filtered(self, states: np.ndarray, params: np.ndarray, step: int) -> tuple[np.ndarray, float]:
        """sign · (V − offset) at ``states`` as the filter reads them (system.canonical_state, the
        filter's τ at ``step``), and the level a margin must exceed to count as certified: the
        filter's threshold, or the model's certified level when no filter runs."""
        canonical = self.system.canonical_state(np.asarray(states, dtype=np.float64))
        values = self.vf.value(canonical, params, horizon=self.tau(step), clamp_params=True, **BEYOND_BOX)
        if self.safety_filter is None:
            convention = safety_convention(self.vf)
            return convention.margins(values), convention.threshold
        return self.safety_filter.convention.margins(values), self.safety_filter.threshold

    def _recoverable(self, x: np.ndarray, beta: np.ndarray, previous: np.ndarray, step: int) -> np.ndarray:
        """β where a change keeps the state on the certified side at the new β, else the previous β:
        an adversary that may move β only in ways a filter can still answer (the evaluation's
        "recoverable" episodes, here as a constraint on the search)."""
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
        _, gradient = self.vf.value_and_gradient(x, beta, horizon=self.tau(step), clamp_params=True, **BEYOND_BOX)
        return np.asarray(self.system.optimal_disturbance(x, gradient, beta), dtype=np.float64)


# ----- checks ---------------------------------------------------------------------------------
def _check_inputs(
    vf: Any, starts: Any, params: Any, horizon_s: Any, dt: Any
) -> tuple[np.ndarray, np.ndarray, float, float, int]:
    if not (hasattr(vf, "value_and_gradient") and hasattr(vf, "system")):
        raise TypeError(f"vf must be a filters.ValueFunction, got {vf!r}")
    system = vf.system
    n, p = system.state_dim, system.param_dim
    states = _float_array("starts", starts)
    if states.ndim != 2 or states.shape[1] != n or states.shape[0] == 0:
        raise ValueError(f"starts must have shape (N, {n}) ({', '.join(system.state_names)}), got {states.shape}")
    if not np.isfinite(states).all():
        raise ValueError("starts contain NaN or infinite values")
    beta = _float_array("params", params)
    if beta.ndim == 1 and beta.shape == (p,):
        beta = np.broadcast_to(beta, (len(states), p))
    if beta.ndim != 2 or beta.shape != (len(states), p):
        raise ValueError(f"params must have shape ({p},) or ({len(states)}, {p}), got {beta.shape}")
    if not np.isfinite(beta).all():
        raise ValueError("params contain NaN or infinite values")
    outside = (beta < system.param_low - 1e-9) | (beta > system.param_high + 1e-9)
    if outside.any():
        column = int(np.argwhere(outside)[0, 1])
        raise ValueError(
            f"params: {system.param_names[column]} lies outside the trained range "
            f"[{system.param_low[column]:g}, {system.param_high[column]:g}]"
        )
    horizon_s, dt = _positive("horizon_s", horizon_s), _positive("dt", dt)
    steps = int(round(horizon_s / dt))
    if steps < 1:
        raise ValueError(f"dt ({dt:g} s) must not exceed horizon_s ({horizon_s:g} s)")
    return states, np.array(beta, dtype=np.float64), horizon_s, dt, steps


def _positive(name: str, value: Any) -> float:
    if isinstance(value, (bool, str, bytes)) or np.ndim(value) != 0:
        raise TypeError(f"{name} must be a number, got {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0):
        raise ValueError(f"{name} must be positive and finite, got {value!r}")
    return number


def _count(name: str, value: Any, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer ≥ {low}, got {value!r}")
    return int(value)


def _make_loop(
    vf: ValueFunction,
    policy: Any,
    filter: SafetyFilter | Literal["default"] | None,  # noqa: A002  (the brief's name: filter=None turns it off)
    filter_kwargs: dict[str, Any] | None,
    horizon_s: float,
    dt: float,
    steps: int,
    countdown: bool | None,
) -> _Loop:
    system = vf.system
    if not (callable(policy) or policy in ("random", "zero")):
        raise ValueError(f"policy must be 'random', 'zero' or a callable (states, params, t) → actions, got {policy!r}")
    if countdown is None:
        countdown = system.problem == "reach"  # as the rocket env: reachable *by the deadline*
    action_space = _action_box(system)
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
    loop = _Loop(vf, system, safety_filter, action_space, policy, steps, dt, horizon_s, bool(countdown))
    if safety_filter is not None:
        probe = _Batch(np.zeros((1, system.state_dim)), np.array([system.nominal_params], dtype=np.float64))
        safety_filter.check_env(_Core(probe, 0, system, action_space))
    return loop


# ----- results --------------------------------------------------------------------------------
@dataclass
class FalsificationResult:
    """The worst outcome found per start, the sequences that produced it, and the violation rate.

    ``outcome`` is min over time of l (see the module docstring); ``failed`` whether it
    contradicts the model's verdict (≤ 0 for avoid, > 0 for reach). ``disturbances`` (N, steps,
    k) and, with ``vary_beta``, ``betas`` (N, steps, p) are the realised per-step inputs of the worst rollout:
    :func:`rollout` with them (and the same policy and seed) replays it. ``worst_by_round``
    (rounds, N) is the worst outcome found up to each round.
    """

    scenario: str
    problem: str
    method: str
    filtered: bool
    starts: np.ndarray
    params: np.ndarray
    start_margin: np.ndarray
    threshold: float | None
    outcome: np.ndarray
    failed: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray | None
    worst_is_model_adversary: np.ndarray
    model_adversary_outcome: np.ndarray | None
    worst_by_round: np.ndarray
    rollouts: int
    horizon_s: float
    dt: float
    segments: int
    seconds: float

    @property
    def count(self) -> int:
        return len(self.outcome)

    @property
    def accepted(self) -> np.ndarray:
        """Whether the filter (or, unfiltered, the model at V vs 0) called each start safe."""
        return self.start_margin > (0.0 if self.threshold is None else self.threshold)

    @property
    def violations(self) -> int:
        return int(np.sum(self.failed))

    @property
    def rate(self) -> float:
        return self.violations / max(1, self.count)

    @property
    def ci(self) -> tuple[float, float]:
        """95 % Wilson interval of the violation rate."""
        return wilson_interval(self.violations, self.count)

    def summary(self) -> dict[str, Any]:
        """The headline numbers, JSON-ready."""
        low, high = self.ci
        return {
            "scenario": self.scenario,
            "method": self.method,
            "filtered": self.filtered,
            "starts": self.count,
            "violations": self.violations,
            "rate": self.rate,
            "ci_low": low,
            "ci_high": high,
            "rollouts": self.rollouts,
            "worst_outcome": float(np.min(self.outcome)) if self.problem == "avoid" else float(np.max(self.outcome)),
            "seconds": self.seconds,
        }


@dataclass
class RolloutResult:
    """One closed-loop rollout per start: outcome (N,), l along the way (N, steps + 1), inputs applied."""

    outcome: np.ndarray
    targets: np.ndarray
    disturbances: np.ndarray | None
    betas: np.ndarray


def _start_margins(loop: _Loop, states: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, float | None]:
    """The starts' margins as the filter reads them, and its threshold (None: no filter)."""
    margins, threshold = loop.margins_as_filtered(states, params, 0)
    return margins, (None if loop.safety_filter is None else threshold)


def _piecewise(values: np.ndarray, steps: int) -> np.ndarray:
    """Step → segment index for ``values.shape[1]`` equal segments of ``steps`` steps."""
    return np.minimum((np.arange(steps + 1) * values.shape[1]) // steps, values.shape[1] - 1)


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
    replay what :func:`falsify` found and to check it against closed forms.
    """
    states, beta0, horizon_s, dt, steps = _check_inputs(vf, starts, params, horizon_s, dt)
    loop = _make_loop(vf, policy, filter, filter_kwargs, horizon_s, dt, steps, countdown)
    system, count = vf.system, len(states)
    if betas is None:
        params_at = lambda step: beta0  # noqa: E731
    else:
        schedule = _float_array("betas", betas)
        if schedule.ndim != 3 or schedule.shape[0] != count or schedule.shape[2] != system.param_dim:
            raise ValueError(f"betas must have shape ({count}, L, {system.param_dim}), got {schedule.shape}")
        schedule = np.clip(schedule, system.param_low, system.param_high)
        index = _piecewise(schedule, steps)
        params_at = lambda step: np.ascontiguousarray(schedule[:, index[step]])  # noqa: E731
    if disturbance is not None and not system.has_disturbance:
        raise ValueError(f"{system.name} has no disturbance: pass disturbance=None")
    if disturbance is None:
        disturbance_at = lambda step, x, beta: None  # noqa: E731
    elif isinstance(disturbance, str):
        if disturbance != "model":
            raise ValueError(f"disturbance must be None, 'model', a callable or an array, got {disturbance!r}")
        disturbance_at = loop.model_disturbance
    elif callable(disturbance):
        disturbance_at = lambda step, x, beta: np.asarray(disturbance(x.copy(), beta.copy(), step * dt), np.float64)  # noqa: E731
    else:
        values = _float_array("disturbance", disturbance)
        k = system.disturbance_dim
        if values.ndim != 3 or values.shape[0] != count or values.shape[2] != k:
            raise ValueError(f"disturbance must have shape ({count}, L, {k}), got {values.shape}")
        index = _piecewise(values, steps)
        disturbance_at = lambda step, x, beta: values[:, index[step]]  # noqa: E731
    noise = loop.policy_noise(np.arange(count), seed)
    outcome, applied, schedule_used, targets = loop.simulate(states, params_at, disturbance_at, noise, record=True)
    return RolloutResult(outcome, targets, applied, schedule_used)


def optimal_policy(vf: ValueFunction, horizon: float | None = None) -> PolicyFn:
    """The model's own optimal control u*(∇V) as a policy: a strong protected agent, e.g. to falsify the
    model's verdict itself with the filter off."""

    def policy(states: np.ndarray, params: np.ndarray, t: float) -> np.ndarray:
        return vf.optimal_control(states, params, horizon=horizon, clamp_params=True, **BEYOND_BOX)

    return policy


# ----- the search -------------------------------------------------------------------------------
def _first_round(rng: np.random.Generator, samples: int, segments: int, dims: int, reserved: int) -> np.ndarray:
    """Round one's unit-coordinate sequences (samples, segments, dims): ``reserved`` placeholder rows
    (the model's d*), constant extreme sequences (at most half the rest), then random ones whose
    entries are uniform or, each with probability ½, at an extreme."""
    z = np.full((samples, segments, dims), 0.5)
    free = samples - reserved
    if free <= 0 or dims == 0:
        return z
    vertex_count = 2**dims
    extremes = min(vertex_count, free // 2)
    if extremes:
        chosen = np.arange(vertex_count) if extremes == vertex_count else rng.choice(vertex_count, extremes, False)
        bits = (chosen[:, None] >> np.arange(dims)) & 1
        z[reserved : reserved + extremes] = bits[:, None, :].astype(np.float64)
    rest = free - extremes
    uniform = rng.uniform(0.0, 1.0, (rest, segments, dims))
    snapped = rng.integers(0, 2, (rest, segments, dims)).astype(np.float64)
    z[reserved + extremes :] = np.where(rng.uniform(size=(rest, segments, dims)) < 0.5, snapped, uniform)
    return z


def _candidate_inputs(
    loop: _Loop,
    d_map: _UnitMap | None,
    flat: np.ndarray,
    start_params: np.ndarray,
    model_rows: np.ndarray | None,
    vary_beta: bool,
    seg_index: np.ndarray,
) -> tuple[Callable[[int], np.ndarray], Callable[[int, np.ndarray, np.ndarray], np.ndarray | None]]:
    """β and disturbance per step for candidate sequences ``flat`` (B, segments, dims) in unit
    coordinates; ``model_rows`` (a mask) play the model's d* instead."""
    system = loop.system
    k = 0 if d_map is None else d_map.dim
    low, span = system.param_low, system.param_high - system.param_low

    def params_at(step: int) -> np.ndarray:
        segment = seg_index[step]
        if not vary_beta or segment == 0:  # the first segment keeps the certified start's β
            return start_params
        return low + flat[:, segment, k:] * span

    def disturbance_at(step: int, x: np.ndarray, beta: np.ndarray) -> np.ndarray | None:
        if d_map is None:
            return None
        d = d_map.to_set(flat[:, seg_index[step], :k], x, beta)
        if model_rows is not None:
            d[model_rows] = loop.model_disturbance(step, x[model_rows], beta[model_rows])
        return d

    return params_at, disturbance_at


def falsify(
    vf: ValueFunction,
    starts: Any,
    params: Any,
    *,
    horizon_s: float,
    dt: float,
    policy: Literal["random", "zero"] | PolicyFn = "random",
    filter: SafetyFilter | Literal["default"] | None = "default",  # noqa: A002  (None: the loop runs unfiltered)
    filter_kwargs: dict[str, Any] | None = None,
    method: Literal["cem", "random"] = "cem",
    samples: int = 16,
    iterations: int = 3,
    segments: int = 8,
    elite_fraction: float = 0.25,
    vary_beta: bool = False,
    recoverable_only: bool = False,
    model_adversary: bool = True,
    countdown: bool | None = None,
    chunk_rows: int = 4096,
    seed: int = 0,
) -> FalsificationResult:
    """Search for disturbance sequences (and β schedules, with ``vary_beta``) that drive the filtered
    closed loop from ``starts`` (N, n) at ``params`` (N, p) or (p,) into failure; see the module docstring.

    ``filter``: ``"default"`` (a :class:`SafetyFilter` built with ``filter_kwargs``), a built one, or
    None (no filter). ``model_adversary``: include the model's d* feedback as one first-round
    candidate per start. ``countdown``: the filter queries V at the time left of ``horizon_s``
    (None: yes for reach problems, as the rocket env does; else at the model's horizon, receding).
    ``iterations`` counts CEM rounds (random shooting has one). ``recoverable_only`` (with
    ``vary_beta``): a β change that would leave the state outside the certified set at the new β
    is refused (β stays), so the search attacks the filter, not the certificate's fixed β.
    """
    begin = time.perf_counter()
    states, beta0, horizon_s, dt, steps = _check_inputs(vf, starts, params, horizon_s, dt)
    if method not in ("cem", "random"):
        raise ValueError(f"method must be 'cem' or 'random', got {method!r}")
    samples, iterations = _count("samples", samples), _count("iterations", iterations)
    segments, chunk_rows = _count("segments", segments), _count("chunk_rows", chunk_rows)
    if segments > steps:
        raise ValueError(f"segments ({segments}) must not exceed the number of steps ({steps})")
    if not (isinstance(elite_fraction, (int, float)) and 0 < elite_fraction <= 1):
        raise ValueError(f"elite_fraction must lie in (0, 1], got {elite_fraction!r}")
    system = vf.system
    if recoverable_only and not vary_beta:
        raise ValueError("recoverable_only restricts β schedules: it needs vary_beta=True")
    if not system.has_disturbance and not vary_beta:
        raise ValueError(f"{system.name} has no disturbance: the adversary needs vary_beta=True (a β schedule)")
    loop = _make_loop(vf, policy, filter, filter_kwargs, horizon_s, dt, steps, countdown)
    loop.recoverable_only = bool(recoverable_only)
    rounds = iterations if method == "cem" else 1
    sign = 1.0 if system.problem == "avoid" else -1.0
    d_map = _UnitMap(system.disturbance_set, "disturbance") if system.has_disturbance else None
    k = d_map.dim if d_map else 0
    p = system.param_dim
    dims = k + (p if vary_beta else 0)
    use_model = bool(model_adversary) and system.has_disturbance
    reserved = 1 if use_model else 0
    elite_count = max(1, int(math.ceil(elite_fraction * samples)))

    span = system.param_high - system.param_low
    count = len(states)
    outcome = np.empty(count)
    best_d = np.zeros((count, steps, k)) if k else None
    best_beta = np.empty((count, steps, p)) if vary_beta else None
    model_outcome = np.full(count, np.nan) if use_model else None
    worst_is_model = np.zeros(count, dtype=bool)
    worst_by_round = np.empty((rounds, count))
    # rows per chunk: at most chunk_rows, and few enough that the per-step arrays stay within RECORD_LIMIT
    recorded = steps * (k + (p if vary_beta else 0) + system.state_dim + system.control_dim)
    starts_per_chunk = max(1, min(chunk_rows, RECORD_LIMIT // max(1, recorded)) // samples)
    seg_index = _piecewise(np.empty((1, segments)), steps)

    for first in range(0, count, starts_per_chunk):
        idx = np.arange(first, min(count, first + starts_per_chunk))
        c = len(idx)
        rows = np.repeat(np.arange(c), samples)  # batch row → start within the chunk
        x0, b0 = states[idx][rows], beta0[idx][rows]
        noise = loop.policy_noise(idx, seed)
        rngs = [np.random.default_rng([seed, 2, int(i)]) for i in idx]
        model_rows = np.zeros(c * samples, dtype=bool)
        if use_model:
            model_rows[::samples] = True
        z = np.stack([_first_round(rng, samples, segments, dims, reserved) for rng in rngs])  # (c, S, seg, dims)
        if use_model and vary_beta:  # d*'s rows keep the start's β throughout
            z[:, 0, :, k:] = ((beta0[idx] - system.param_low) / np.where(span > 0, span, 1.0))[:, None]
        best_score = np.full(c, np.inf)
        elite_z = np.zeros((c, 0, segments, dims))
        elite_score = np.zeros((c, 0))
        for round_ in range(rounds):
            if round_ > 0:  # CEM: sample around the refitted Gaussians
                mean, std = elite_z.mean(axis=1), np.maximum(elite_z.std(axis=1), MIN_STD)
                z = np.stack([rng.standard_normal((samples, segments, dims)) for rng in rngs])
                z = np.clip(mean[:, None] + std[:, None] * z, 0.0, 1.0)
            flat = z.reshape(c * samples, segments, dims)
            first_round_model = use_model and round_ == 0

            model = model_rows if first_round_model else None
            params_at, disturbance_at = _candidate_inputs(loop, d_map, flat, b0, model, vary_beta, seg_index)
            result, applied, used_beta, _ = loop.simulate(
                x0, params_at, disturbance_at, noise, rows, record_betas=vary_beta
            )
            score = (sign * result).reshape(c, samples)
            if first_round_model:
                model_outcome[idx] = result[model_rows]
                # d*'s realised play, averaged per segment: a seed for the Gaussian like any other row
                seen = np.broadcast_to(x0[model_rows, None], (c, steps, system.state_dim))
                unit = d_map.to_unit(applied[model_rows], seen, b0[model_rows, None])
                averaged = np.stack([unit[:, seg_index[:-1] == s].mean(axis=1) for s in range(segments)], axis=1)
                z[:, 0, :, :k] = averaged
            best_in_round = np.argmin(score, axis=1)
            improved = score[np.arange(c), best_in_round] < best_score
            picked = np.arange(c) * samples + best_in_round
            targets = idx[improved]
            best_score[improved] = score[np.arange(c), best_in_round][improved]
            if k:
                best_d[targets] = applied[picked[improved]]
            if vary_beta:
                best_beta[targets] = used_beta[picked[improved]]
            worst_is_model[targets] = (best_in_round[improved] == 0) if first_round_model else False
            worst_by_round[round_, idx] = sign * best_score
            # the elite pool: this round's samples and the elites kept from before
            pool_z = np.concatenate([elite_z, z], axis=1)
            pool_score = np.concatenate([elite_score, score], axis=1)
            order = np.argsort(pool_score, axis=1, kind="stable")[:, :elite_count]
            elite_z = np.take_along_axis(pool_z, order[:, :, None, None], axis=1)
            elite_score = np.take_along_axis(pool_score, order, axis=1)
        outcome[idx] = sign * best_score

    margins, threshold = _start_margins(loop, states, beta0)
    return FalsificationResult(
        scenario=system.name,
        problem=system.problem,
        method=method,
        filtered=loop.safety_filter is not None,
        starts=states,
        params=beta0,
        start_margin=margins,
        threshold=threshold,
        outcome=outcome,
        failed=rollout_contradicts(sign, outcome),
        disturbances=best_d,
        betas=best_beta,
        worst_is_model_adversary=worst_is_model,
        model_adversary_outcome=model_outcome,
        worst_by_round=worst_by_round,
        rollouts=count * samples * rounds,
        horizon_s=horizon_s,
        dt=dt,
        segments=segments,
        seconds=round(time.perf_counter() - begin, 2),
    )
