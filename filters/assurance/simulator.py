"""The filtered closed loop, simulated for a batch of starts at once, on the engine.

    policy → SafetyFilterVectorWrapper → the vector env's step with the adversary's disturbance and β

The loop steps a native vector env under the vector safety filter
(:mod:`filters.assurance.engine`): the env users step, with the adversary's channel.
:func:`make_closed_loop` builds a loop's settings (a :class:`~filters.assurance.engine.FilteredLoop`)
with its arguments checked; :func:`rollout` is its public form (one rollout per start, e.g. to
replay what the falsifier found), and :mod:`filters.assurance.falsify` drives it with candidate
sequences. ``ClosedLoop``, the stand-in loop this module held before the engine, is a deprecated
name of ``FilteredLoop``.

The policy is ``"random"`` (uniform actions in the actuator box, one fixed draw per start and
step: common random numbers, so candidates of one start face the same policy), ``"zero"``, or a
callable ``(states, params, t) → actions``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from filters.assurance.arguments import LoopInputs, check_loop_inputs, float_array
from filters.assurance.engine import CLOSED_LOOP_QUERY, DisturbanceAt, FilteredLoop, ParamsAt, Simulation
from filters.assurance.input_sets import action_box
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction
from safe_envs.deprecation import renamed_keywords
from safe_envs.systems.base import ControlAffineSystem

__all__ = [
    "CLOSED_LOOP_QUERY",
    "DisturbanceFn",
    "FilteredLoop",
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


def __getattr__(name: str) -> Any:
    """``ClosedLoop``: the deprecated name of :class:`FilteredLoop` (the loop now runs on the engine)."""
    if name == "ClosedLoop":
        warnings.warn(
            "filters.assurance.simulator.ClosedLoop is deprecated: the closed loop runs on the engine "
            "(filters.assurance.engine.FilteredLoop, built by make_closed_loop)",
            DeprecationWarning,
            stacklevel=2,
        )
        return FilteredLoop
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_closed_loop(
    vf: ValueFunction,
    policy: Any,
    requested: SafetyFilter | Literal["default"] | None,
    filter_kwargs: dict[str, Any] | None,
    horizon_s: float,
    dt: float,
    steps: int,
    countdown: bool | None,
    certified_moves_only: bool = False,
) -> FilteredLoop:
    """The closed loop of ``vf``'s system under ``policy`` and the ``requested`` filter (the public
    ``safety_filter`` argument), with the arguments checked."""
    system = vf.system
    if not (callable(policy) or policy in ("random", "zero")):
        raise ValueError(f"policy must be 'random', 'zero' or a callable (states, params, t) → actions, got {policy!r}")
    if countdown is None:
        countdown = system.problem == "reach"  # as the rocket env: reachable *by the deadline*
    action_space = action_box(system)
    if requested is None:
        if filter_kwargs:
            raise ValueError("filter_kwargs need a filter: safety_filter=None switches it off")
        safety_filter = None
    elif isinstance(requested, str) and requested == "default":
        safety_filter = SafetyFilter(vf, **(filter_kwargs or {}))
    elif isinstance(requested, SafetyFilter):
        if filter_kwargs:
            raise ValueError("pass filter_kwargs or a built SafetyFilter, not both")
        safety_filter = requested
    else:
        raise ValueError(f"safety_filter must be 'default', a SafetyFilter or None (off), got {requested!r}")
    loop = FilteredLoop(
        vf, system, safety_filter, action_space, policy, steps, dt, horizon_s, bool(countdown), certified_moves_only
    )
    loop.engine(1)  # binds the filter to the engine's env now: a filter that cannot serve it is refused here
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


@renamed_keywords(vf="value_function", params="beta", filter="safety_filter")
def rollout(
    value_function: ValueFunction,
    starts: Any,
    beta: Any,
    disturbance: np.ndarray | DisturbanceFn | Literal["model"] | None = None,
    *,
    horizon_s: float,
    dt: float,
    betas: np.ndarray | None = None,
    policy: Literal["random", "zero"] | PolicyFn = "zero",
    safety_filter: SafetyFilter | Literal["default"] | None = "default",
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
    inputs = check_loop_inputs(value_function, starts, beta, horizon_s, dt)
    loop = make_closed_loop(
        value_function, policy, safety_filter, filter_kwargs, inputs.horizon_s, inputs.dt, inputs.steps, countdown
    )
    params_at = _scheduled_params(value_function.system, inputs, betas)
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
    if schedule.ndim != 3 or schedule.shape[0] != count or schedule.shape[2] != system.beta_dim:
        raise ValueError(f"betas must have shape ({count}, L, {system.beta_dim}), got {schedule.shape}")
    schedule = np.clip(schedule, system.beta_low, system.beta_high)
    segment = segment_of_step(schedule.shape[1], inputs.steps)
    return lambda step: np.ascontiguousarray(schedule[:, segment[step]])


def _given_disturbance(loop: FilteredLoop, inputs: LoopInputs, disturbance: Any) -> DisturbanceAt:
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
