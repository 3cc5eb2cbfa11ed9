"""The engine of every filtered closed loop the assurance layer simulates: a native vector env under
:class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper`.

    policy → SafetyFilterVectorWrapper (the decision users get) → the vector env's step: actuator
    saturation, the adversary's disturbance and β (its channel, :mod:`safe_envs.vector.adversary`),
    the system's Euler step

:func:`closed_loop_env` picks the env: the scenario's own vector env where ``vf``'s system is the
registered scenario's (air3d, rocket_landing, three_vehicle), else a
:class:`~safe_envs.vector.system_env.SystemVectorEnv` built from the system's description (a
plugin system, a system with changed constants, the human's FRT). The filter reads the env's
action space (the rocket's thrust box, say); the random policy draws in the loop's actuator box.
The env's
sub-envs are placed at the starts, step on past their episodes' ends (the loop runs a fixed
horizon), and take β, the disturbance and the filter's time-to-go from the adversary's channel.

:class:`FilteredLoop` holds one loop's settings and steps batches of rollouts on that engine; the
falsifier (:mod:`filters.assurance.falsify`) and :func:`filters.assurance.simulator.rollout`
drive it. The loop treats the system's control as the protected agent's action. The policy is
``"random"`` (uniform actions in the actuator box, one fixed draw per start and step: common
random numbers, so candidates of one start face the same policy), ``"zero"``, or a callable
``(states, params, t) → actions``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from filters.assurance.outcome import ClosedLoopOutcome
from filters.guard.convention import SafetyConvention, safety_convention
from filters.guard.safety_filter import SafetyFilter
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.value_function import ValueFunction
from safe_envs.scenarios import get_system, scenario_names
from safe_envs.systems.base import ControlAffineSystem
from safe_envs.vector import ParamVectorEnv
from safe_envs.vector.air3d import Air3DVectorEnv
from safe_envs.vector.rocket_landing import RocketLandingVectorEnv
from safe_envs.vector.system_env import SystemVectorEnv
from safe_envs.vector.three_vehicle import ThreeVehicleVectorEnv

__all__ = ["CLOSED_LOOP_QUERY", "FilteredLoop", "Simulation", "closed_loop_env"]

#: β per step: step → (B, p)
ParamsAt = Callable[[int], np.ndarray]
#: the disturbance per step: (step, states (B, n), β (B, p)) → (B, k), or None for none
DisturbanceAt = Callable[[int, np.ndarray, np.ndarray], np.ndarray | None]

#: the closed loop's value queries clamp β to the trained range and let V extrapolate beyond the
#: trained box (a closed loop leaves it), as the filter's own queries do
CLOSED_LOOP_QUERY = {"clamp_beta": True, "outside_states": "extrapolate"}

#: the scenarios' vector envs, with the arguments that leave the loop to the adversary's channel
SCENARIO_ENVS: dict[str, tuple[type[ParamVectorEnv], dict[str, Any]]] = {
    "air3d": (Air3DVectorEnv, {"beta_schedule": "constant", "pursuer": "pure_pursuit"}),
    "rocket_landing": (RocketLandingVectorEnv, {"beta_schedule": "constant"}),
    "three_vehicle": (ThreeVehicleVectorEnv, {"beta_schedule": "constant", "pursuer": "straight", "walls": False}),
}


def _is_registered_system(system: ControlAffineSystem) -> bool:
    """Whether ``system`` is its registered scenario's system, constants and all."""
    if system.name not in SCENARIO_ENVS or system.name not in scenario_names():
        return False
    registered = get_system(system.name)
    return type(registered) is type(system) and registered.describe() == system.describe()


def filtered_stepper(envs: Any, safety_filter: SafetyFilter | None) -> Any:
    """What steps a filtered closed loop on the vector env ``envs``: the env under
    :class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper` with ``safety_filter`` bound to
    it (its convention settled for this env), or the env itself where no filter runs (None).
    Every closed loop of the assurance layer (the falsifiers, the certificates, the evaluation)
    is stepped through what this returns."""
    return envs if safety_filter is None else SafetyFilterVectorWrapper(envs, safety_filter)


def closed_loop_env(system: ControlAffineSystem, num_envs: int, dt: float, steps: int) -> ParamVectorEnv:
    """The engine's vector env of ``num_envs`` rollouts of ``system`` for ``steps`` steps of ``dt``:
    reset, held past its episodes' ends, with no autoreset (see the module docstring)."""
    kwargs = {"dt": dt, "max_time": steps * dt, "autoreset_mode": AutoresetMode.DISABLED}
    if _is_registered_system(system):
        env_class, scenario_kwargs = SCENARIO_ENVS[system.name]
        if system.name == "rocket_landing":  # the filter's time-to-go is held by the loop
            scenario_kwargs = {**scenario_kwargs, "landing_deadline": system.horizon}
        envs = env_class(num_envs, **kwargs, **scenario_kwargs)
    else:
        envs = SystemVectorEnv(num_envs, system=system, **kwargs)
    envs.reset_alike(seed=0)  # one reset: every rollout is placed at its start before it runs
    envs.hold_episodes()
    return envs


class Simulation(NamedTuple):
    """What :meth:`FilteredLoop.simulate` returns for a batch of B rollouts."""

    #: the closed-loop outcome per rollout (B,), :class:`~filters.assurance.outcome.ClosedLoopOutcome`
    outcome: np.ndarray
    #: the disturbances applied (B, steps, k); None for a system without disturbance
    disturbances: np.ndarray | None
    #: β per step (B, steps, p), where recorded
    betas: np.ndarray | None
    #: l (the constraint carried in) at t = 0 and after every step (B, steps + 1), where recorded
    target_history: np.ndarray | None
    #: the states at t = 0 and after every step (B, steps + 1, n), where recorded
    state_history: np.ndarray | None = None


@dataclass
class FilteredLoop:
    """Everything one simulation of the filtered closed loop needs (fixed across the falsifier's rounds).

    ``certified_moves_only``: a β change is refused (β stays) where it would leave the state on
    the uncertified side at the new β (:meth:`keep_certified_moves`).
    """

    vf: ValueFunction
    system: ControlAffineSystem
    safety_filter: SafetyFilter | None
    action_space: gym.spaces.Box
    policy: Any
    steps: int
    dt: float
    horizon_s: float
    countdown: bool
    certified_moves_only: bool = False
    #: the engines built so far, by batch size: (vector env, what steps it: the filter's wrapper or the env)
    engines: dict[int, tuple[ParamVectorEnv, Any]] = field(default_factory=dict, repr=False, compare=False)
    #: the verdict's convention where no filter runs: the model's own (its problem's sign, certified level)
    model_convention: SafetyConvention = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.model_convention = safety_convention(self.vf)

    def engine(self, count: int) -> tuple[ParamVectorEnv, Any]:
        """The vector env of ``count`` rollouts and what steps it (the filter's wrapper, or the env
        itself without a filter); built once per batch size, the filter bound to it."""
        if count not in self.engines:
            envs = closed_loop_env(self.system, count, self.dt, self.steps)
            stepper = filtered_stepper(envs, self.safety_filter)
            self.engines[count] = (envs, stepper)
        return self.engines[count]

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
        record_states: bool = False,
    ) -> Simulation:
        """Roll the batch (B, n) out for ``steps`` steps on the engine. ``noise`` holds the random
        policy's actions per start, (starts, steps, m); ``noise_rows`` maps batch rows to its starts.
        ``record_states`` keeps the path of every rollout (to replay a falsified loop's states)."""
        system, count = self.system, len(states)
        envs, stepper = self.engine(count)
        x = system.wrap_state(np.array(states, dtype=np.float64))
        envs.place(x, params_at(0))
        zero = np.zeros((count, system.disturbance_dim)) if system.has_disturbance else None
        disturbances = np.zeros((count, self.steps, system.disturbance_dim)) if system.has_disturbance else None
        betas = np.empty((count, self.steps, system.beta_dim)) if record_betas else None
        target_history = np.empty((count, self.steps + 1)) if record_targets else None
        state_history = np.empty((count, self.steps + 1, system.state_dim)) if record_states else None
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
            if state_history is not None:
                state_history[:, step] = x
            if step == self.steps:
                break
            actions = self._policy_actions(step, x, beta, noise, noise_rows, count)
            envs.set_adversary_betas(beta)
            envs.hold_safety_horizon(self.tau(step))
            raw = disturbance_at(step, x, beta)
            if raw is not None:  # the env saturates it alike (the same call on the same bits)
                disturbances[:, step] = system.disturbance_set.project(raw, x, beta)
            if system.has_disturbance:
                envs.set_adversary_inputs(zero if raw is None else raw)
            if betas is not None:
                betas[:, step] = beta
            stepper.step(actions)
            x = envs.system_states()
        return Simulation(outcome.lowest, disturbances, betas, target_history, state_history)

    def margins_as_filtered(self, states: np.ndarray, params: np.ndarray, step: int) -> tuple[np.ndarray, float]:
        """sign · (V − offset) at ``states`` as the filter reads them (system.canonical_state, the
        filter's τ at ``step``), and the level a margin must exceed to count as certified: the
        filter's threshold, or the model's certified level when no filter runs."""
        canonical = self.system.canonical_state(np.asarray(states, dtype=np.float64))
        values = self.vf.with_options(**CLOSED_LOOP_QUERY).value(canonical, params, horizon=self.tau(step))
        if self.safety_filter is None:
            return self.model_convention.margins(values), self.model_convention.threshold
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
