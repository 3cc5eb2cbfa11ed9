"""The safety filter's decision: which action an env receives, from a parameter-conditioned V alone.

Three ways to act (``method``):

- ``"lookahead"`` (the default where the env's action is the system's control): a one-step minimax on V itself.
  Candidate controls (the policy's own action, u*(∇V), the control set's extreme points) are each scored by their
  worst margin after ``lookahead_time`` over candidate disturbances (d*(∇V), the disturbance set's extreme points),
  in one network query; the policy's action passes if its score beats ``threshold``, else the candidate whose held
  paths score best is applied (:mod:`filters.guard.lookahead_holds`). It does not rest on the sign of one gradient,
  which a learned V gets wrong often enough near the boundary. Where every input set is a box, the extreme points
  contain u*(∇V) and d*(∇V) for any ∇V: the look-ahead asks for V alone (:attr:`SafetyFilter.gradient_free`).
  Where the system declares faces of its state box unsafe beyond (``unsafe_beyond_bounds``: beyond them the
  network extrapolates and nothing says the state is safe), a successor beyond one scores below the threshold
  and the policy's action is tested wherever the state is within a step of one, so the filter keeps inside.
- ``"gradient"`` (the human–robot env, and the smooth variants): the policy's action passes
  while the safety margin m = V (avoid) or −V (reach) at the current state exceeds
  ``threshold``; otherwise the value function's optimal safe action u*(∇V) replaces it.
- ``"trajectory"`` (the default where the env declares its agent's ``motion_model``): the agent's
  own predicted paths checked against the time-indexed tube (:mod:`filters.guard.trajectory`).

``mode="adaptive"`` queries V at the environment's current β, ``mode="nominal"`` at a fixed β — the difference
the paper is about. Two smoother variants reduce chattering: ``smoothing="blend"`` mixes policy and safe action
as the margin shrinks, and ``smoothing="cbf"`` treats V as a control barrier function and projects the policy's
action onto {u : ṁ(x, u, d*) ≥ −α (m − threshold)} (a one-constraint QP with a closed-form solution), falling
back to the safe action at the threshold (:mod:`filters.guard.cbf`).

Where the opponent's admitted inputs move β (the human's headings move the belief), it plans against the β
reachable within its horizon (:meth:`SafetyFilter.planning_beta`); ``beta_used`` reports the β read from the env.

:meth:`SafetyFilter.decide` decides for a batch of envs on arrays, one network query per stage;
:meth:`SafetyFilter.filter` reaches it from env cores (the single-env wrapper, the evaluation), the vector
wrapper from a vector env's arrays; :meth:`SafetyFilter.check_env` binds an env.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from filters.guard.cbf import cbf_projection
from filters.guard.config import FilterConfig
from filters.guard.convention import CONVENTION_QUERY, safety_convention
from filters.guard.lookahead_holds import held_scores
from filters.guard.lookahead_terms import (
    AffineTerms,
    affine_terms,
    beyond_declared_faces,
    box_samples,
    candidate_inputs,
    lookahead_successors,
    near_declared_faces,
)
from filters.guard.model_warnings import warn_about_model
from filters.guard.rows import CoreRows, EnvRows, shared_horizon
from filters.guard.trajectory import TrajectoryCheck
from filters.model.value_function import ValueFunction
from safe_envs.deprecation import renamed_method

__all__ = ["SafetyFilter"]

_FIRST, _NONE = np.zeros(1, dtype=np.intp), np.zeros(0, dtype=np.intp)  # needed rows of a single env
_FIRST.flags.writeable = _NONE.flags.writeable = False


class SafetyFilter:
    """The filter's decision for one or many environments (their ``unwrapped`` cores)."""

    def __init__(self, value_function: ValueFunction, config: FilterConfig | None = None, **options: Any):
        """``config`` (a :class:`FilterConfig`) with ``options`` replacing its fields, e.g.
        ``SafetyFilter(vf, mode="nominal")``."""
        if not (hasattr(value_function, "value") and hasattr(value_function, "system")):
            raise TypeError(f"value_function must be a filters.ValueFunction, got {value_function!r}")
        config = FilterConfig.build(config, **options)
        self.config = config
        self.value_function = value_function
        self.system = value_function.system
        self.mode = config.mode
        self.requested_threshold = config.threshold
        self.smoothing = config.smoothing
        self.blend_width = config.blend_width
        self.cbf_rate = config.cbf_rate
        self.nominal_beta = None if config.nominal_beta is None else self._check_nominal_beta(config.nominal_beta)
        self.convention = safety_convention(value_function, None, self.requested_threshold)
        self.requested_method = config.method
        self.method = config.method or "gradient"  # None settles on the env in check_env
        self.lookahead_time = config.lookahead_time
        self.opponent_steps = 0 if config.opponent_steps is None else config.opponent_steps  # settled by the env
        self._lookahead_band: float | None = None
        self._face_band: np.ndarray | None = None
        self._query = value_function.with_options(**CONVENTION_QUERY)

    def _check_nominal_beta(self, nominal_beta: Any) -> np.ndarray:
        beta = np.asarray(nominal_beta, dtype=np.float64).reshape(-1)
        names, low, high = self.system.beta_names, self.system.beta_low, self.system.beta_high
        if beta.shape != (len(names),):
            raise ValueError(f"nominal_beta must have {len(names)} entries ({', '.join(names)}), got {beta.shape}")
        if not np.all(np.isfinite(beta)):
            raise ValueError(f"nominal_beta contains NaN or infinite values: {beta}")
        outside = (beta < low - 1e-9) | (beta > high + 1e-9)
        if np.any(outside):
            i = int(np.argmax(outside))
            raise ValueError(
                f"nominal_beta {names[i]}={beta[i]:g} is outside the trained range [{low[i]:g}, {high[i]:g}]"
            )
        return beta

    @property
    def sign(self) -> float:
        """+1 where the filter keeps out of {V ≤ 0}, −1 where it keeps inside."""
        return self.convention.sign

    @property
    def threshold(self) -> float:
        """The margin below which the filter overrides the policy."""
        return self.convention.threshold

    def check_env(self, core: Any) -> None:
        """Refuse environments the filter cannot serve, naming the reason."""
        system = getattr(core, "system", None)
        if system is None or not hasattr(core, "safety_state"):
            raise ValueError(
                "the environment does not offer the safety interface (safe_envs.core.SafetyInterfaceMixin)"
            )
        if system.name != self.value_function.scenario:
            raise ValueError(
                f"value function is for {self.value_function.scenario!r}, the env simulates {system.name!r}"
            )
        if self.smoothing == "cbf" and not core.action_is_control:
            raise ValueError("smoothing='cbf' needs an env whose action is the system's control")
        if self.requested_method == "lookahead" and not core.action_is_control:
            raise ValueError("method='lookahead' needs an env whose action is the system's control")
        motion_model = getattr(core, "motion_model", None)
        if self.requested_method == "trajectory" and motion_model is None:
            raise ValueError("method='trajectory' needs an env that declares its agent's motion_model")
        if self.requested_method == "trajectory" and self.smoothing != "none":
            raise ValueError("method='trajectory' chooses among candidate paths itself: use smoothing='none'")
        if self.requested_method is None:
            # the default, by the closed-loop numbers (benchmarks/filter_methods.py): the agent's own
            # path where the tube describes something else, else the one-step look-ahead on V
            if self.smoothing != "none":
                self.method = "gradient"
            elif motion_model is not None:
                self.method = "trajectory"
            else:
                self.method = "lookahead" if core.action_is_control else "gradient"
        # the margin's sign, offset and threshold for this env (filters.guard.convention)
        self.convention = safety_convention(self.value_function, core, self.requested_threshold)
        self.opponent_steps = self._settle_opponent_steps(core)
        if self.method == "trajectory":
            self._trajectory = TrajectoryCheck.for_env(self.value_function, self.convention, core)
        warn_about_model(self.value_function, core, self.threshold, self.sign)

    def _settle_opponent_steps(self, core: Any) -> int:
        """The env steps over which the decision plans against the opponent's moves of β: the
        configured number, else those of the decision's horizon at the env's dt (the trajectory
        check's H, the look-ahead's step), none for the gradient method, which looks no further."""
        if self.config.opponent_steps is not None:
            return int(self.config.opponent_steps)
        dt = float(getattr(core, "dt", 0.0) or 0.0) if getattr(core, "opponent_moves_beta", True) else 0.0
        if dt <= 0:
            return 0
        if self.method == "trajectory":
            horizon = core.safety_horizon if core.safety_horizon is not None else self.value_function.horizon
        elif self.method == "lookahead":
            horizon = self.lookahead_time
        else:
            return 0
        return max(1, int(math.ceil(float(horizon) / dt - 1e-9)))

    def planning_beta(self, params: np.ndarray) -> np.ndarray:
        """The β the decision's queries use for β ``params`` (N, p): the one the opponent can move it
        to within :attr:`opponent_steps` whose tube holds the others' (the system's
        ``beta_within_reach_of_opponent``; β itself for most systems)."""
        if not self.opponent_steps:
            return params
        return np.asarray(self.system.beta_within_reach_of_opponent(params, self.opponent_steps), dtype=np.float64)

    def beta_used(self, core: Any) -> np.ndarray:
        """The β the filter queries now: the true one (adaptive) or the nominal one."""
        if self.mode == "adaptive":
            return np.array(core.beta, dtype=np.float64)
        if self.nominal_beta is not None:
            return self.nominal_beta.copy()
        return core.nominal_filter_beta()

    params_used = renamed_method("params_used", "beta_used")  # the 0.1 names, removed in 0.3
    planning_params = renamed_method("planning_params", "planning_beta")

    def filter(
        self, cores: Sequence[Any], policy_actions: np.ndarray, rows: CoreRows | None = None
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Actions to apply (N, a) for policy actions (N, a), with per-env details.

        A non-finite policy action never reaches an env: it counts as unsafe and the safe action
        replaces it (``invalid_action`` in the details). The decision itself is :meth:`decide`'s,
        on the cores' states and β; ``rows``: ``CoreRows(cores)``, where the caller keeps one.
        """
        first = cores[0]
        if len(cores) == 1:  # the per-step path of one wrapped env
            states, params = first.safety_state()[None], self.beta_used(first)[None]
            horizon = first.safety_horizon
        else:
            states = np.stack([core.safety_state() for core in cores])
            params = np.stack([self.beta_used(core) for core in cores])
            horizon = shared_horizon([core.safety_horizon for core in cores])
        policy = np.asarray(policy_actions, dtype=np.float32)
        if policy.size != len(cores) * first.action_space.shape[0]:
            raise ValueError(
                f"policy actions must have shape ({len(cores)}, {first.action_space.shape[0]}), got {policy.shape}"
            )
        policy = policy.reshape(len(cores), *first.action_space.shape)
        return self.decide(states, params, policy, horizon, CoreRows(cores) if rows is None else rows)

    def decide(
        self,
        states: np.ndarray,
        params: np.ndarray,
        policy: np.ndarray,
        horizon: float | np.ndarray | None,
        envs: EnvRows,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The decision for N envs given as arrays: states (N, n), β used (N, p), float32 policy
        actions (N, *action shape) in the envs' own units, and the time-to-go (None, one number, or
        an (N,) array). ``envs`` answers the few per-env reads a decision may need (:class:`EnvRows`).
        Each stage is one batched query for all N: V everywhere, then ∇V and the candidates where the
        margin is close. Returns the actions to apply and the per-env details, as :meth:`filter`."""
        if len(policy) == 1:  # on Python floats: a third of the numpy calls' cost on one row
            invalid = np.array([not all(map(math.isfinite, policy[0].tolist()))])
        else:
            invalid = ~np.isfinite(policy).all(axis=1)
        vf = self._query
        reported, params = params, self.planning_beta(params)
        # V alone decides where the policy passes untouched; ∇V is computed only where it is needed.
        # beyond the trained box the network extrapolates; the details flag it (``outside_domain``)
        value = vf.value(states, params, horizon=horizon)
        value = value - self.convention.offset
        margin = self.sign * value
        check_below = self.closer_look_below()
        look = (margin <= check_below) | invalid
        if self.method == "trajectory" and self._trajectory.workspace is not None:
            look |= self._trajectory.near_workspace_edge(envs.motion_states(np.arange(len(policy))))
        if self.method == "lookahead" and self.system.unsafe_beyond_limits is not None:
            look |= near_declared_faces(self.system, self.face_band(), states)
        if len(policy) == 1:
            needed = _FIRST if look[0] else _NONE
        else:
            needed = np.flatnonzero(look)
        applied = policy.copy()
        active = invalid.copy()
        no_safe = np.zeros(len(policy), dtype=bool)
        if needed.size and self.method == "trajectory":
            applied[needed], no_safe[needed] = self._trajectory_choice(envs, needed, policy, params, invalid)
            active |= np.any(applied != policy, axis=1)
        elif needed.size:
            sub_states, sub_params = states[needed], params[needed]
            sub_horizon = horizon[needed] if isinstance(horizon, np.ndarray) else horizon
            if self.method == "lookahead" and self.gradient_free:
                gradient = None  # the look-ahead over box inputs needs V alone
            else:
                _, gradient = vf.value_and_gradient(sub_states, sub_params, horizon=sub_horizon)
            chosen = policy[needed]
            sub_margin = margin[needed]
            space = envs.action_space
            if self.method == "lookahead":
                safe, policy_safe, found = self._lookahead(space, sub_states, sub_params, gradient, chosen, sub_horizon)
                no_safe[needed] = ~found
                replace = ~policy_safe
            else:
                no_safe[needed] = sub_margin <= 0  # inside the tube: by V, no action keeps it safe
                safe = self._safe_actions(envs, needed, sub_states, sub_params, gradient)
                if self.smoothing == "blend":
                    weight = np.clip((self.threshold + self.blend_width - sub_margin) / self.blend_width, 0.0, 1.0)
                    chosen = ((1 - weight[:, None]) * chosen + weight[:, None] * safe).astype(np.float32)
                elif self.smoothing == "cbf":
                    chosen = cbf_projection(
                        self.system,
                        self.sign,
                        self.cbf_rate,
                        self.threshold,
                        (sub_states, sub_params, gradient, sub_margin),
                        chosen,
                        (space.low, space.high),
                    )
                replace = sub_margin <= self.threshold
            replace |= invalid[needed]
            chosen[replace] = safe[replace]
            applied[needed] = chosen
            active |= np.any(applied != policy, axis=1)
        return applied, self._details(active, value, margin, reported, invalid, states, no_safe)

    def _trajectory_choice(
        self, envs: EnvRows, needed: np.ndarray, policy: np.ndarray, params: np.ndarray, invalid: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The trajectory check's actions for the rows ``needed`` (the policy's where its own path is
        clear and finite), and where no clear path was found."""
        chosen = policy[needed]
        finite = np.where(np.isfinite(chosen), chosen, 0.0)  # a NaN action is scored as 0, then replaced
        motion_states = envs.motion_states(needed)
        safe, policy_safe, clear = self._trajectory.decide(motion_states, params[needed], finite, self.threshold)
        replace = ~policy_safe | invalid[needed]
        chosen[replace] = safe[replace]
        return chosen, ~clear

    def closer_look_below(self) -> float:
        """The margin at or below which a decision takes the closer look (∇V, the candidates): the
        threshold plus the method's band (the look-ahead's, the trajectory check's skip band, the
        blend's width), the threshold alone for the plain gradient method, and every margin (inf)
        for the CBF projection, which acts on every step."""
        if self.method == "lookahead":
            return self.threshold + self.lookahead_band()
        if self.method == "trajectory":
            return self.threshold + self._trajectory.skip_band()
        if self.smoothing == "none":
            return self.threshold
        return self.threshold + self.blend_width if self.smoothing == "blend" else np.inf

    def face_band(self) -> np.ndarray:
        """How near a declared face the look-ahead tests the policy whatever V says (per coordinate):
        a quarter more than the coordinate's largest change over one look-ahead step, over every
        candidate pair on 2,048 random states of the box (computed once)."""
        if self._face_band is None:
            system = self.system
            states, params = box_samples(system, 2048, seed=1)
            gradient = None if self.gradient_free else self.value_function.value_and_gradient(states, params)[1]
            controls, disturbances = self._candidate_inputs(states, params, gradient, None)
            terms = affine_terms(system, states, params)
            following = lookahead_successors(system, self.lookahead_time, states, controls, disturbances, terms)
            change = np.abs(following - states[:, None, None, :]).reshape(-1, system.state_dim).max(axis=0)
            self._face_band = 1.25 * change
        return self._face_band

    def _details(self, active, value, margin, params, invalid, states, no_safe) -> dict[str, np.ndarray]:
        return {
            "filter_active": active,
            "no_safe_action": no_safe,
            "value": value,
            "margin": margin,
            "beta_used": params,
            "invalid_action": invalid,
            "outside_domain": ~self.value_function.in_domain(states),
        }

    @functools.cached_property
    def gradient_free(self) -> bool:
        """Whether the look-ahead's candidates need no ∇V: every input set is a box, whose extreme
        points contain the optimal input of every direction (u*(∇V) and d*(∇V) among them)."""
        system = self.system
        sets = [system.control_set] + ([system.disturbance_set] if system.has_disturbance else [])
        return not any(input_set.candidates_need_direction for input_set in sets)

    # ----- the look-ahead filter -------------------------------------------------------------
    def _candidate_inputs(self, states, params, gradient, policy) -> tuple[np.ndarray, np.ndarray | None]:
        """:func:`~filters.guard.lookahead_terms.candidate_inputs` with this filter's sign."""
        return candidate_inputs(self.system, self.sign, self.gradient_free, states, params, gradient, policy)

    def _successor_margins(
        self,
        states: np.ndarray,
        params: np.ndarray,
        controls: np.ndarray,
        disturbances: np.ndarray | None,
        horizon,
        terms: AffineTerms | None = None,
        faces: bool = True,
    ) -> np.ndarray:
        """The margin after ``lookahead_time`` for every (control, disturbance) pair, (n, K, J): one
        query. ``terms``: :func:`~filters.guard.lookahead_terms.affine_terms` of these states and
        β, where the caller keeps them. ``faces``: successors beyond a face the system declares
        unsafe beyond score below the threshold
        (:func:`~filters.guard.lookahead_terms.beyond_declared_faces`); False: V's margin alone."""
        h = self.lookahead_time
        if terms is None:
            terms = affine_terms(self.system, states, params)
        following = lookahead_successors(self.system, h, states, controls, disturbances, terms)  # (n, K, J, s)
        shape = following.shape[:3]
        beta = np.repeat(terms.clamped_params, shape[1] * shape[2], axis=0)
        # a receding filter (horizon None) asks for the same time-to-go; a deadline counts down
        # (one number for all rows, or one per row, repeated for its candidate pairs)
        if isinstance(horizon, np.ndarray):
            later = np.repeat(np.maximum(horizon.astype(np.float64) - h, 0.0), shape[1] * shape[2])
            count = len(later)
        else:
            later, count = (None if horizon is None else max(float(horizon) - h, 0.0)), None
        # successors of checked states, wrapped above: the per-call checks are skipped
        vf = self.value_function
        values = vf.trusted_value(following.reshape(-1, states.shape[1]), vf.check_horizon(later, count), beta)
        margins = self.convention.margins(values).reshape(shape)
        return beyond_declared_faces(self.system, self.threshold, following, margins) if faces else margins

    def _lookahead(
        self, space: Any, states, params, gradient, policy, horizon
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(best safe action per env, whether the policy's own action keeps the margin, whether any
        candidate does) by a one-step minimax on V: each candidate control is scored by its worst
        successor margin over the candidate disturbances; the policy passes if its score beats the
        threshold, else the candidate whose hold scores best (:func:`held_scores`) replaces it. A
        row where no candidate's one-step score beats it has no safe option (``no_safe_action``).

        Two queries: the policy's own control for every row first, then the other candidates only
        for the rows whose policy fails (or is not finite). The best safe action of a row whose
        policy passes is never applied, so it is not computed: that row returns its own control."""
        controls, disturbances = self._candidate_inputs(states, params, gradient, policy)
        own = controls[:, :1]
        terms = affine_terms(self.system, states, params)
        policy_scores = self._successor_margins(states, params, own, disturbances, horizon, terms).min(axis=2)[:, 0]
        policy_safe = policy_scores > self.threshold
        best = own[:, 0].copy()
        found = policy_safe.copy()
        rows = np.flatnonzero(~policy_safe | ~np.isfinite(policy).all(axis=1))
        if rows.size:
            sub_horizon = horizon[rows] if isinstance(horizon, np.ndarray) else horizon
            sub_disturbances = None if disturbances is None else disturbances[rows]
            others = controls[rows, 1:]
            scores = self._successor_margins(
                states[rows], params[rows], others, sub_disturbances, sub_horizon, terms.take(rows)
            )
            # the replacement: the candidate whose hold scores best (filters.guard.lookahead_holds)
            held = held_scores(self, states[rows], params[rows], others, sub_disturbances, sub_horizon, scores)
            best[rows] = others[np.arange(len(rows)), np.argmax(held, axis=1)]
            found[rows] = scores.min(axis=2).max(axis=1) > self.threshold
        safe = np.minimum(np.maximum(best.reshape(len(states), *space.shape), space.low), space.high)
        return safe.astype(np.float32), policy_safe, found

    def lookahead_band(self) -> float:
        """How far beyond the threshold the look-ahead must start: a quarter more than the largest
        change of the margin over one look-ahead step seen on 2,048 random states (computed once).
        A state farther from the threshold cannot reach it before the next step's look-ahead."""
        if self._lookahead_band is None:
            states, params = box_samples(self.system, 2048, seed=0)
            if self.gradient_free:
                values, gradient = self.value_function.value(states, params), None
            else:
                values, gradient = self.value_function.value_and_gradient(states, params)
            controls, disturbances = self._candidate_inputs(states, params, gradient, None)
            later = self._successor_margins(states, params, controls, disturbances, None, faces=False)
            change = np.abs(later - self.convention.margins(values)[:, None, None])
            self._lookahead_band = float(1.25 * change.max())
        return self._lookahead_band

    def _safe_actions(self, envs: EnvRows, rows: np.ndarray, states: np.ndarray, params: np.ndarray, gradient):
        """The value function's safe action for the envs ``rows`` (their states, β and ∇V), from ∇V."""
        if envs.action_is_control:
            controls = self.system.optimal_control(states, gradient, params)
            space = envs.action_space
            return np.clip(controls.reshape(len(rows), *space.shape), space.low, space.high).astype(np.float32)
        return envs.actions_from_gradients(rows, gradient, params)
