"""The ``verified`` filter mode: the policy's action passes only where a proof covers it.

Where the look-ahead filter (:mod:`filters.guard.decision`) scores candidates by V at sampled
successors, this filter decides by proofs, for one step at a time. By default (``bound_policy=False``)
the proofs are the proof file's alone, a look-up per step:

1. the policy's control passes where the state lies in an ANY_CONTROL cell of the proof file
   (:mod:`filters.assurance.prove`, :class:`~filters.model.proved_cells.ProvedCells`): every
   control is proved there;
2. otherwise, where the state lies in a SAFE or INTO_S cell, the cell's proved candidate is
   applied: its successors from every state of the cell are proved to lie in S = {V ≥ δ};
3. otherwise (outside the proved cells) the candidate (the control set's low vertex, centre or
   high vertex) of the best sampled worst-case successor is applied, flagged ``proved=False``.

With ``bound_policy=True`` it also bounds at the very state (:mod:`filters.model.bounds`), which
passes the policy more often at several times the cost (the Air3D model card gives both): in
step 1 the policy also passes where a sound lower bound of V over every Euler successor of the
state under its control (saturated as the env saturates it), against every disturbance of the
set, is at least δ (IBP's bound first; CROWN's only where IBP's leaves the verdict open, which
gives CROWN's verdict); in step 3 every candidate is bounded at the state, the best proved one is
applied, and where none is proved, the candidate with the highest lower bound, flagged.

Every decision reports whether the state lies in such a cell (``in_proved_cell``) and flags the
states that do not (``outside_proved_cells``): there, the proof file does not promise that a proved
action exists at the *next* step. If every state of S lay in such cells (the proof were complete),
steps 1–2 would always prove the step, and the state would never leave S.

This module builds on :mod:`filters.model` (the bounds, the proof file, the numpy network),
:mod:`filters.guard.action_chain` and Gymnasium alone, so that it can move under
:mod:`filters.guard` unchanged, as the guard's ``mode="verified"`` (the Air3D model card,
``docs/models/air3d.md``, reports the proof and this mode's cost).

:meth:`VerifiedFilter.decide_one` is the wrapper's per-step path: the same decision for one
state, its cell looked up on Python floats and the four successor boxes of a state outside the
proved cells in one call (``tests/test_verified_one_state.py`` checks it against :meth:`decide`).
With ``bound_policy=True``, in a SAFE or INTO_S cell it first looks the policy's action up among
proofs per (cell, control sub-interval), each bounded once over the whole cell and kept across
steps (:mod:`filters.assurance.cell_control_proofs`): a step that meets a proved pair needs no bound.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from filters.assurance.cell_control_proofs import CellControlProofs
from filters.guard.action_chain import action_chain
from filters.model.air3d_bounds import SUCCESSORS_BEYOND
from filters.model.blas_threads import numpy_blas_limit
from filters.model.bounds import CANDIDATE_SIGNS, IntervalNetwork
from filters.model.numpy_network import NumpyValueNetwork
from filters.model.proved_cells import ANY_CONTROL, FILE_NAME, OUTSIDE, SAFE, UNPROVED, ProvedCells
from filters.model.value_function import ValueFunction

__all__ = ["VerifiedFilter", "VerifiedFilterWrapper"]


class VerifiedFilter:
    """One-step proofs of safety for the filter's decisions (see the module docstring).

    ``cells``: the proof file's cells (a :class:`ProvedCells`, a path, or None: the model folder's
    ``proved_cells.npz`` where it exists). ``level``: δ (default: the cells' level, else the model's
    certified level). ``dt``: the env's Euler step (the successors are proved for it).
    ``bound_policy``: bound the policy's own successors where the state's cell does not prove every
    control, and the candidates' at a state outside the proved cells (True). With False (the
    default: no bound at all, a look-up per step), the policy passes only in ANY_CONTROL cells,
    another proved cell applies its candidate at once, and outside the proved cells the candidate
    of the best sampled worst-case successor is applied, flagged unproved. ``control_splits``: K, the sub-intervals of
    the control range for :meth:`decide_one`'s proofs per (cell, sub-interval), kept across steps
    (:mod:`filters.assurance.cell_control_proofs`; 0: none, every step bounds its own state).
    """

    def __init__(
        self,
        value_function: ValueFunction,
        cells: ProvedCells | str | Path | None = None,
        level: float | None = None,
        dt: float = 0.0025,
        method: str = "crown",
        bound_policy: bool = False,
        control_splits: int = 4,
    ):
        self.value_function = value_function
        self.system = value_function.system
        if cells is None and value_function.directory is not None:
            default = Path(value_function.directory) / FILE_NAME
            cells = default if default.is_file() else None
        if cells is not None and not isinstance(cells, ProvedCells):
            cells = ProvedCells.load(cells, tuple(self.system.periodic_dims))
        self.cells = cells
        if level is None:
            level = cells.level if cells is not None else value_function.certified_level
        if level is None:
            raise ValueError("no level δ: pass level=, a proof file, or a model with a certified level")
        self.level = float(level)
        if cells is not None and not np.isclose(cells.level, self.level, rtol=0, atol=1e-15):
            raise ValueError(f"the proof file proves level {cells.level}, not {self.level}")
        sha = None if cells is None else cells.extra.get("weights_sha256")
        if sha is not None and str(sha) and str(sha) != str(value_function.metadata.get("weights_sha256", "")):
            raise ValueError("the proof file was made for other weights (weights_sha256 differs)")
        self.dt = float(dt)
        proof_dt = None if cells is None else cells.extra.get("dt")
        if proof_dt is not None and float(proof_dt) != self.dt:
            raise ValueError(f"the proof file proves steps of dt = {float(proof_dt)} s, not {self.dt} s")
        self.method = method
        self.bound_policy = bool(bound_policy)
        numpy_network = NumpyValueNetwork.from_network(value_function.network, dtype=np.float64)
        self.bounds = IntervalNetwork(numpy_network, value_function.horizon)
        periodic = self.system.periodic_dims
        self._bounded = [i for i in range(self.system.state_dim) if i not in periodic]
        self._candidates: dict[tuple, Any] = {}  # by β: decide_one's candidates (_candidates_at)
        use_pairs = cells is not None and self.bound_policy and control_splits > 0
        self.cell_controls = CellControlProofs(cells, self.bounds, control_splits) if use_pairs else None

    def successor_lower_bound(self, states: np.ndarray, params: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """A sound lower bound (N,) of V over every Euler successor of each state under its control
        (N, 1) (exactly as the env applies it) and every disturbance."""
        points = np.concatenate([states, params], axis=1)
        low, high = self.bounds.successor_box(points, points, controls[:, 0], controls[:, 0], self.dt)
        return self._successors_in_box(low, high)

    def _policy_lower(self, points: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The policy's successor lower bound (N,) at points (N, n + p) under controls (N,), for its
        proof against δ: IBP's bound where IBP alone settles the proof (its lower bound ≥ δ, or its
        upper bound < δ, which CROWN's lower bound then lies below too), else CROWN's ∩ IBP's, as
        :meth:`successor_lower_bound` (where IBP leaves it open, the same number)."""
        low, high = self.bounds.successor_box(points, points, controls, controls, self.dt)
        return self._proving_lower(low, high)

    def _box_lower(self, low: np.ndarray, high: np.ndarray, control_low: float, control_high: float) -> np.ndarray:
        """The lower bounds (N,) of V over every successor of the boxes (N, n + p) under every
        control of [control_low, control_high]: :meth:`_proving_lower`'s (−inf where a successor may
        leave the model's box). The bound of a (cell, sub-interval) pair."""
        u_low, u_high = np.full(len(low), control_low), np.full(len(low), control_high)
        s_low, s_high = self.bounds.successor_box(low, high, u_low, u_high, self.dt)
        return self._proving_lower(s_low, s_high)

    def _proving_lower(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """:meth:`_policy_lower` over given successor boxes (N, n + p)."""
        inside = self._inside_box(low, high)
        lower = np.full(len(low), -np.inf)
        if inside.any():
            i_low, i_high = self.bounds.ibp_bounds(low[inside], high[inside])
            lower[inside] = i_low
            open_rows = (i_low < self.level) & (i_high >= self.level)
            if open_rows.any() and self.method != "ibp":
                rows = np.flatnonzero(inside)[open_rows]
                lower[rows] = np.maximum(self._without_ibp(low[rows], high[rows]), i_low[open_rows])
        return lower

    def _without_ibp(self, low: np.ndarray, high: np.ndarray, chunk: int = 64) -> np.ndarray:
        """The lower bound of ``method`` over the boxes, less the IBP intersection that
        :meth:`IntervalNetwork.value_bounds` adds (the caller has IBP's), in its chunks."""
        if self.method != "crown":
            return self.bounds.value_bounds(low, high, self.method)[0]
        parts = [
            self.bounds.crown_bounds(low[b : b + chunk], high[b : b + chunk])[0] for b in range(0, len(low), chunk)
        ]
        return np.concatenate(parts)

    def _inside_box(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Whether each box's bounded coordinates lie in the model's box."""
        system = self.system
        bounded = self._bounded
        return np.all(
            (low[:, bounded] >= system.state_low[bounded]) & (high[:, bounded] <= system.state_high[bounded]), axis=1
        )

    def _successors_in_box(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """V's lower bound over the successor boxes, −inf where a box leaves the model's box."""
        inside = self._inside_box(low, high)
        lower = np.full(len(low), -np.inf)
        if inside.any():
            lower[inside] = self.bounds.value_bounds(low[inside], high[inside], self.method)[0]
        return lower

    def candidate_lower_bounds(self, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        """(N, 3): each candidate's sound successor lower bound at each state (the candidate as the
        env applies a float32 action: within 2⁻²⁴ of the vertex, which the bound covers)."""
        points = np.concatenate([states, params], axis=1)
        # every candidate's boxes in one successor-box call and one bound call (rows candidate-major)
        many = np.concatenate([points] * len(CANDIDATE_SIGNS))
        low, high = self.bounds.successor_box(many, many, *self._candidate_controls(points), self.dt)
        return self._successors_in_box(low, high).reshape(len(CANDIDATE_SIGNS), len(points)).T

    def _candidate_controls(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The candidates' control intervals (3N,), (3N,) at points (N, n + p), candidate-major."""
        controls = [self.bounds.candidate_controls(points, points, sign) for sign in CANDIDATE_SIGNS]
        return np.concatenate([c[0] for c in controls]), np.concatenate([c[1] for c in controls])

    def _policy_and_candidates(self, point: np.ndarray, control: float) -> tuple[float, np.ndarray | None]:
        """At one point (1, n + p) outside the proved cells: the policy's :meth:`_policy_lower` and,
        where it is not proved, the candidates' :meth:`candidate_lower_bounds` row (3,), from one
        successor-box call for all four (where no box lies in the model's box: no bound at all, and
        no box where a few float operations show it, :data:`SUCCESSORS_BEYOND`)."""
        u_low, u_high = self._candidates_at(point[0, self.system.state_dim :], intervals=True)
        beyond = SUCCESSORS_BEYOND.get(self.system.name)
        if beyond is not None:
            reach = max(abs(control), *np.abs(u_low).tolist(), *np.abs(u_high).tolist())
            if beyond(self.system, point[0].tolist(), reach, self.dt):
                return -math.inf, np.full(len(u_low), -np.inf)
        many = np.repeat(point, 1 + len(u_low), axis=0)
        low, high = self.bounds.successor_box(many, many, np.r_[control, u_low], np.r_[control, u_high], self.dt)
        if not self._inside_box(low, high).any():
            return -math.inf, np.full(len(u_low), -np.inf)
        sampled_out = self._policy_fails_at_samples(point, control)  # then no bound can prove it: none computed
        lower = -math.inf if sampled_out else float(self._proving_lower(low[:1], high[:1])[0])
        return lower, None if lower >= self.level else self._successors_in_box(low[1:], high[1:])

    def _policy_fails_at_samples(self, point: np.ndarray, control: float) -> bool:
        """Whether V at the policy's successor of the extreme or the zero disturbance, computed by the
        numpy network, lies below δ by more than 10⁻⁶ (far more than the pass's a-priori error,
        ~10⁻¹¹, and the successor's rounding times V's slope): then the exact V there is below δ,
        and no sound lower bound over a box holding that successor reaches δ. A shortcut past the
        bound (same verdict); never a proof."""
        system, n = self.system, self.system.state_dim
        states, params = np.repeat(point[:, :n], 3, axis=0), np.repeat(point[:, n:], 3, axis=0)
        d_low = np.asarray(system.disturbance_set.low(states[:1], params[:1]), dtype=np.float64)
        d_high = np.asarray(system.disturbance_set.high(states[:1], params[:1]), dtype=np.float64)
        disturbances = np.concatenate([d_low, 0.5 * (d_low + d_high), d_high])
        following = system.euler_step(states, np.full((3, 1), control), disturbances, params, self.dt)
        return bool(self.bounds.network.value(following, self.bounds.tau, params).min() < self.level - 1e-6)

    def candidate_point_scores(self, states: np.ndarray, params: np.ndarray) -> np.ndarray:
        """(N, 3): each candidate's smallest V over the successors of the extreme and the zero
        disturbance (the centre of the set): a score, not a bound (the cheap mode's choice where
        no proof speaks)."""
        system = self.system
        network = self.bounds.network
        d_low = np.asarray(system.disturbance_set.low(states, params), dtype=np.float64)
        d_high = np.asarray(system.disturbance_set.high(states, params), dtype=np.float64)
        actions = self.candidate_actions(params)  # (N, 3, 1)
        count, k = len(states), len(CANDIDATE_SIGNS)
        # every (candidate, disturbance) pair of every state in one Euler step and one network pass
        controls = np.repeat(np.transpose(actions, (1, 0, 2)), 3, axis=0).reshape(-1, actions.shape[2])
        disturbances = np.tile(np.concatenate([d_low, 0.5 * (d_low + d_high), d_high]), (k, 1))
        many_states, many_params = np.tile(states, (3 * k, 1)), np.tile(params, (3 * k, 1))
        following = system.euler_step(many_states, controls, disturbances, many_params, self.dt)
        values = network.value(following, self.bounds.tau, many_params)
        return values.reshape(k, 3, count).min(axis=1).T

    def candidate_actions(self, params: np.ndarray) -> np.ndarray:
        """(N, 3, 1): the candidates' controls (low vertex, centre, high vertex) at β."""
        high = np.asarray(self.system.control_set.high(np.zeros((len(params), self.system.state_dim)), params))
        return np.stack([sign * high for sign in CANDIDATE_SIGNS], axis=1)

    def decide(
        self, states: np.ndarray, params: np.ndarray, policy: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Actions (N, 1) float32 for states (N, n), β (N, p) and policy actions (N, 1), with the
        details: ``policy_proved``, ``proved`` (the applied action's successors are proved in S),
        ``source`` ("policy", "cell", "state" or "none"), ``in_proved_cell``,
        ``outside_proved_cells``, ``proved_outside_s`` (the state lies in a cell proved outside S),
        ``successor_lower`` (the applied action's bound, where computed: for a proved policy
        action IBP's where IBP alone proves it) and ``filter_active``.
        numpy's OpenBLAS is held at one thread meanwhile: the bounds' products are small."""
        with numpy_blas_limit():
            return self._decide(states, params, policy)

    def _decide(self, states, params, policy) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        states = np.atleast_2d(np.asarray(states, dtype=np.float64))
        params = np.atleast_2d(np.asarray(params, dtype=np.float64))
        policy = np.asarray(policy, dtype=np.float32).reshape(len(states), -1)
        count = len(states)
        finite = np.all(np.isfinite(policy), axis=1)
        if self.cells is not None:
            kind, cell_control, _ = self.cells.lookup(np.concatenate([states, params], axis=1))
        else:
            kind, cell_control = np.zeros(count, dtype=np.int64), np.zeros(count, dtype=np.int64)
        # in an ANY_CONTROL cell every control is proved: the policy passes with no bound of its own
        any_control = finite & (kind == ANY_CONTROL)
        in_cell = kind >= SAFE  # the proved kinds (PROVED_KINDS)
        # the control the env will apply: its float64 copy of the float32 action, saturated
        raw = np.where(finite[:, None], policy.astype(np.float64), 0.0)
        lower = np.full(count, -np.inf)
        lower[any_control] = np.nan
        bound = finite & ~any_control & self.bound_policy
        if bound.any():
            control = np.asarray(self.system.control_set.project(raw[bound], states[bound], params[bound]))
            points = np.concatenate([states[bound], params[bound]], axis=1)
            lower[bound] = self._policy_lower(points, control.astype(np.float64)[:, 0])
        policy_proved = any_control | (finite & (lower >= self.level))
        applied = policy.copy()
        source = np.where(policy_proved, "policy", "none").astype(object)
        proved = policy_proved.copy()
        rows = np.flatnonzero(~policy_proved)
        if len(rows):
            actions = self.candidate_actions(params[rows])  # (r, 3, 1)
            from_cell = in_cell[rows]
            if from_cell.any():
                chosen = rows[from_cell]
                index = np.asarray([CANDIDATE_SIGNS.index(int(c)) for c in cell_control[chosen]])
                applied[chosen] = actions[from_cell, index].astype(np.float32)
                proved[chosen] = True
                source[chosen] = "cell"
                lower[chosen] = np.nan  # proved by the cell, not bounded here
            others = rows[~from_cell]
            if len(others):
                score = self.candidate_lower_bounds if self.bound_policy else self.candidate_point_scores
                bounds = score(states[others], params[others])
                best = np.argmax(bounds, axis=1)
                applied[others] = actions[~from_cell][np.arange(len(others)), best].astype(np.float32)
                lower[others] = bounds[np.arange(len(others)), best]
                proved[others] = (lower[others] >= self.level) & self.bound_policy
                source[others] = np.where(proved[others], "state", "none")
                if not self.bound_policy:
                    lower[others] = np.nan  # a point score, not a bound
        details = {
            "policy_proved": policy_proved,
            "proved": proved,
            "source": source.astype(str),
            "in_proved_cell": in_cell,
            "outside_proved_cells": ~in_cell,
            "proved_outside_s": kind == OUTSIDE,
            "successor_lower": lower,
            "filter_active": np.any(applied != policy, axis=1) | ~finite,
        }
        return applied, details

    def decide_one(self, state: Any, params: Any, action: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """:meth:`decide` for one state (n,), β (p,) and policy action (m,): the action (m,) float32
        and the details as Python scalars, the same as :meth:`decide`'s row for them. The wrapper's
        per-step path: the cell look-up on Python floats (:meth:`ProvedCells.lookup_one`), the
        candidates' actions kept per β, and no bound and few numpy calls where the policy passes on
        its cell. In a SAFE or INTO_S cell the policy's action is first looked up among the proofs
        per (cell, control sub-interval) (``control_splits``; a pair is bounded over its whole cell
        at its third meeting): where one proves it, ``successor_lower`` is NaN (proved over the whole cell,
        not bounded at this state); where none does, the state is bounded as in :meth:`decide`."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        params = np.asarray(params, dtype=np.float64).reshape(-1)
        policy = np.asarray(action, dtype=np.float32).reshape(-1)
        finite = all(map(math.isfinite, policy.tolist()))
        kind, cell_control, row = UNPROVED, 0, -1
        values = state.tolist() + params.tolist()
        if self.cells is not None:
            kind, cell_control, row = self.cells.lookup_one(values)
        in_cell = kind >= SAFE  # the proved kinds (PROVED_KINDS)
        details = {"in_proved_cell": in_cell, "outside_proved_cells": not in_cell, "proved_outside_s": kind == OUTSIDE}
        if finite and kind == ANY_CONTROL:  # every control is proved in the cell: no bound
            details.update(policy_proved=True, proved=True, source="policy", successor_lower=math.nan)
            details["filter_active"] = False
            return policy.copy(), details
        with numpy_blas_limit():
            return self._decide_one(state, params, policy, finite, (in_cell, cell_control, row, values), details)

    def _decide_one(self, state, params, policy, finite, cell, details):
        in_cell, cell_control, row, values = cell
        point = np.concatenate([state, params])[None]
        lower, bounds, by_pair = -math.inf, None, False
        if finite and self.bound_policy:
            control = self.system.control_set.project(policy.astype(np.float64)[None], state[None], params[None])
            control = np.asarray(control, dtype=np.float64)[:, 0]
            if in_cell and self.cell_controls is not None:  # the (cell, sub-interval) proof, kept
                context = (self.level, self.bounds.tau, self.dt, self.method)
                by_pair = self.cell_controls.proves(
                    row, values, float(control[0]), context, self.level, self._box_lower
                )
            if by_pair:
                lower = math.nan  # proved by the pair's bound over the whole cell, not bounded here
            elif in_cell:
                lower = float(self._policy_lower(point, control)[0])
            else:  # the candidates' bounds may follow: every box in one call
                lower, bounds = self._policy_and_candidates(point, float(control[0]))
        policy_proved = by_pair or (finite and lower >= self.level)
        details["policy_proved"] = policy_proved
        if policy_proved:
            applied, proved, source = policy.copy(), True, "policy"
        elif in_cell:  # the cell's proved candidate
            applied = self._candidates_at(params)[CANDIDATE_SIGNS.index(cell_control)].copy()
            proved, source, lower = True, "cell", math.nan
        else:
            if bounds is None:
                score = self.candidate_lower_bounds if self.bound_policy else self.candidate_point_scores
                bounds = score(state[None], params[None])[0]
            best = int(np.argmax(bounds))
            applied, lower = self._candidates_at(params)[best].copy(), float(bounds[best])
            proved = lower >= self.level and self.bound_policy
            source = "state" if proved else "none"
            if not self.bound_policy:
                lower = math.nan  # a point score, not a bound
        details.update(proved=proved, source=source, successor_lower=lower)
        details["filter_active"] = bool(np.any(applied != policy)) or not finite
        return applied, details

    def _candidates_at(self, params: np.ndarray, intervals: bool = False) -> Any:
        """At β (p,): the candidates' actions (3, m) as the env gets them (float32) or, with
        ``intervals``, their control intervals (3,), (3,) (:meth:`_candidate_controls`), each kept
        per β (a run sees a handful of β values: a dict is emptied when it holds 64). Like
        :meth:`candidate_actions`, they read β alone (the control set's vertices at β, whatever the
        state)."""
        key = (tuple(params.tolist()), intervals)
        found = self._candidates.get(key)
        if found is None:
            if intervals:
                found = self._candidate_controls(np.concatenate([np.zeros(self.system.state_dim), params])[None])
            else:
                found = self.candidate_actions(params[None])[0].astype(np.float32)
            if len(self._candidates) >= 64:
                self._candidates.clear()
            self._candidates[key] = found
        return found


class VerifiedFilterWrapper(gym.Wrapper):
    """Gymnasium wrapper: the :class:`VerifiedFilter` between a policy and an env whose action is the
    system's control (Air3D), directly above the core (or above wrappers that leave actions alone).

    ``info`` gains ``verified_*`` entries: ``verified_proved``, ``verified_policy_proved``,
    ``verified_source``, ``verified_in_proved_cell``, ``verified_outside_proved_cells``,
    ``verified_successor_lower``, ``filter_active`` and ``applied_action``. ``options``: the
    :class:`VerifiedFilter`'s (``bound_policy=True`` for the per-state bounds).
    """

    def __init__(self, env: gym.Env, value_function: ValueFunction, cells: Any = None, **options: Any):
        super().__init__(env)
        core = env.unwrapped
        if not getattr(core, "action_is_control", False):
            raise ValueError("the verified filter needs an env whose action is the system's control")
        if core.system.name != value_function.scenario:
            raise ValueError(
                f"value function is for {value_function.scenario!r}, the env simulates {core.system.name!r}"
            )
        if not action_chain(env).is_identity:
            raise ValueError("the verified filter judges the core's own action: place action wrappers above it")
        options.setdefault("dt", float(core.dt))
        self.verified_filter = VerifiedFilter(value_function, cells, **options)
        self._core = core

    def step(self, action: Any):
        core = self._core
        applied, details = self.verified_filter.decide_one(core.safety_state(), core.beta, action)
        observation, reward, terminated, truncated, info = self.env.step(applied)
        info.update(
            verified_proved=details["proved"],
            verified_policy_proved=details["policy_proved"],
            verified_source=details["source"],
            verified_in_proved_cell=details["in_proved_cell"],
            verified_outside_proved_cells=details["outside_proved_cells"],
            verified_successor_lower=details["successor_lower"],
            filter_active=details["filter_active"],
            applied_action=applied,
        )
        return observation, reward, terminated, truncated, info
