"""The filter's trajectory check: the agent's own predicted path against the time-indexed tube.

Where the value function describes something other than the agent (the human's forward reachable
tube in the human–robot env), the agent is safe over the next H seconds if, at every step t of
its predicted path p(t), p(t) lies outside the tube at time-to-go τ = t: the human cannot be
there by then. The env declares the agent's motion (:class:`safe_envs.motion.MotionModel`); the
check tries, in one batched network query, the policy's action for one step followed by each of
the model's continuations (held turn rates, turn-then-straight, ...), and passes the policy's
action if one such path keeps the margin above the threshold at every step. Otherwise it takes
the candidate first action nearest the policy's with a safe continuation, so the filter stays
least restrictive, and where none is safe, the one whose best path has the largest worst margin.

"Clear" means the agent's disc of radius r (the env's ``safety_offset``, the collision radius)
misses the tube: V above the threshold plus the model's path tolerance (:func:`path_tolerance`, the
tube's own error, measured against sampled human paths and stored with the model) at the path's
point and at 18 points round it, 6 on a ring of radius r/2 and 12 on one of radius r. V − r at the
point alone would not do: V is not a distance, and across the tube's edge it grows faster than the
distance (``python -m filters.assurance.path_tolerance human_robot`` finds V − r up to 0.86 at points r from a
position the human reaches). The rings leave gaps narrower than 0.16 r; for the human's tube,
every reachable position carries its initial disc (radius 0.1 m = r/3), which cannot fit in one.

Where the system declares ``tube_ball(params, tau)`` (a ball that holds the tube at each τ: for the
human, its start disc grown by its top speed), a disc point outside that ball is clear without a
query, and a path point whose whole disc lies outside it needs none: the human cannot reach it by
then, whatever the network says. The ball is
exact where the tolerance above is only a bound, so it also stops the tolerance from closing gaps
the human cannot reach. The policy's path is scored at its centres first (a disc's margin is at
most its centre's), and the candidates in stages bounded the same way (:meth:`TrajectoryCheck.decide`).

The check is receding: each step it asks again from the new state and β, so a path once found
safe need not be followed; it only has to exist.

States far from the tube skip the check (:meth:`TrajectoryCheck.skip_band`): every tested point
lies within r + ``max_speed · H`` of the agent, V changes by at most L per unit of distance, and
the tube only grows with τ, so a large enough margin at τ = H keeps every point of every path clear.
Where the system declares the ball, an agent too far from it for any path's disc to touch it by
each checked time passes without a query (the same decision: every point would score +inf).

A decision checks β once (as every query would, with the query's options) and keeps the
network's reading of it (``ValueFunction.encoded_beta``), so that its queries, several per
decision and each of a few to a few hundred points, skip both: the network's matmuls are most of
what is left (``benchmarks/human_robot_filter_cost.py``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ["TrajectoryCheck"]


class _Beta(NamedTuple):
    """One decision's β: checked (N, p), as the network reads it (None on an accelerator), and
    the tube's ball at the checked times (centres (N, d), radii (N, C); None without one)."""

    params: np.ndarray
    encoded: np.ndarray | None
    ball: tuple[np.ndarray, np.ndarray] | None

    def take(self, rows: np.ndarray) -> _Beta:
        encoded = None if self.encoded is None else self.encoded[rows]
        ball = None if self.ball is None else (self.ball[0][rows], self.ball[1][rows])
        return _Beta(self.params[rows], encoded, ball)


class TrajectoryCheck:
    """Scores candidate paths of the agent against the tube; one instance per (model, env) pair."""

    def __init__(
        self,
        query: Any,
        convention: Any,
        motion_model: Any,
        horizon: float,
        check_every: int = 1,
        tube_ball: Any = None,
        workspace: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        """``query``: the value function view the filter queries (options set); ``horizon``: H (s);
        ``check_every``: check the path at every this many env steps (and always at its end);
        ``tube_ball``: the system's ``tube_ball(params, tau)`` where it declares one (a ball that
        holds the tube at each τ), so that path points outside it are clear without a query;
        ``workspace``: the env's (low, high) box for the agent's position (the first coordinates of
        its motion state), where it declares one: a path point outside it is never clear."""
        self.query = query
        self.tube_ball = tube_ball
        self.workspace = (
            None if workspace is None else tuple(np.asarray(bound, dtype=np.float64) for bound in workspace)
        )
        self.convention = convention
        self.motion = motion_model
        steps = max(1, int(round(horizon / motion_model.dt)))
        self.steps = steps
        #: indices of the checked steps; their time-to-go is the end of that step
        self.checked = np.unique(np.r_[np.arange(check_every - 1, steps, check_every), steps - 1])
        self.times = motion_model.dt * (self.checked + 1)
        #: candidate paths (P, S, a): the motion model's primitives over the whole horizon
        self.paths = np.asarray(motion_model.continuations(steps), dtype=np.float64)
        self.tolerance = path_tolerance(query, self.times)
        self.disc = disc_points(convention.offset)
        self._lipschitz: float | None = None
        self._skip_band: float | None = None
        #: (C,) how far the agent's disc may reach beyond its position by each checked time
        self._agent_reach = self.convention.offset + motion_model.max_speed * self.times
        query.check_horizon(self.times, len(self.times))  # every τ a decision asks is in the trained range

    @classmethod
    def for_env(cls, value_function: Any, convention: Any, core: Any) -> TrajectoryCheck:
        """The check for an env core that declares its agent's ``motion_model``: over its
        ``safety_horizon`` (the model's horizon if None), with the system's ``tube_ball`` and the
        env's ``workspace`` where they are declared."""
        horizon = core.safety_horizon if core.safety_horizon is not None else value_function.horizon
        path_query = value_function.with_options(clamp_beta=True, outside_states="clamp")
        tube_ball = getattr(core.system, "tube_ball", None)
        workspace = getattr(core, "workspace", None)
        return cls(path_query, convention, core.motion_model, horizon, tube_ball=tube_ball, workspace=workspace)

    def worst_margins(
        self, motion_states: np.ndarray, params: np.ndarray, actions: np.ndarray, centre_only: bool = False
    ) -> np.ndarray:
        """(n, K): the lowest margin of the agent's disc (its centre alone with ``centre_only``) along
        each path of actions (n, K, S, a), less the tolerance at each point's time-to-go."""
        beta = self._beta(motion_states, params)
        centres = self._centres(motion_states, actions)
        centre = self._centre_margins(centres, beta)
        if centre_only:
            return centre.min(axis=2)
        return self._disc_margins(centres, beta, centre).min(axis=2)

    def _beta(self, motion_states: np.ndarray, params: np.ndarray) -> _Beta:
        """β checked once for a decision (as every query would check it), with the network's
        reading of it and the tube's ball, so that the decision's queries and stages skip all three."""
        if not np.isfinite(motion_states).all():
            raise ValueError("the agent's motion states contain NaN or infinite values")
        params = self.query.checked_beta(params, len(motion_states))
        # the ball bounds a tube to keep out of (an avoid convention): outside it nothing is reached
        ball = None if self.tube_ball is None or self.convention.sign <= 0 else self.tube_ball(params, self.times)
        return _Beta(params, self.query.encoded_beta(params), ball)

    def _value(self, points: np.ndarray, beta: _Beta, rows: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """V at points (m, d) for the β of ``rows`` (m,) at the time-to-go of ``steps`` (m,)."""
        encoded = None if beta.encoded is None else beta.encoded[rows]
        points = self.query.checked_states(points)
        return self.query.trusted_value(points, self.times[steps], beta.params[rows], encoded)

    def _centres(self, motion_states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(n, K, C, d): the agent's predicted points at the checked steps of each path (n, K, S, a)."""
        return self.motion.predict(motion_states, actions)[:, :, self.checked]

    def _centre_margins(self, centres: np.ndarray, beta: _Beta, inside: bool = True) -> np.ndarray:
        """(n, K, C): each path point's own margin less the tolerance at its step; +inf where the
        point lies outside the tube's ball (the tube cannot reach it by then); one query."""
        margins = np.full(centres.shape[:3], np.inf)
        ball = beta.ball
        if ball is None:
            asked = np.ones(centres.shape[:3], dtype=bool)
        else:
            asked = _norm(centres - ball[0][:, None, None, :]) <= ball[1][:, None, :]
        env, _, step = np.nonzero(asked)
        if env.size:
            values = self._value(centres[asked], beta, env, step)
            margins[asked] = self.convention.sign * values - self.tolerance[step]
        if inside and self.workspace is not None:  # a point outside the workspace ends the episode: not clear
            low, high = self.workspace
            margins[np.any((centres < low) | (centres > high), axis=-1)] = -np.inf
        return margins

    def _disc_margins(self, centres: np.ndarray, beta: _Beta, centre: np.ndarray) -> np.ndarray:
        """(n, K, C): the lowest margin over each path point's disc, from its centre's margin
        ``centre`` (:meth:`_centre_margins`) and one query of its ring points; a ring point outside
        the tube's ball is clear without a query."""
        margins = centre.copy()
        ball = beta.ball
        if ball is None:
            near = np.ones(centres.shape[:3], dtype=bool)
        else:  # a disc more than its radius outside the ball misses the tube
            distance = _norm(centres - ball[0][:, None, None, :])
            near = distance <= ball[1][:, None, :] + self.convention.offset
        env, _, step = np.nonzero(near)
        if not env.size:
            return margins
        points = centres[near][:, None, :] + self.disc[1:]  # (m, R, d): the rings
        if ball is None:
            asked = np.ones(points.shape[:2], dtype=bool)
        else:
            asked = _norm(points - ball[0][env][:, None, :]) <= ball[1][env, step][:, None]
        row, _ = np.nonzero(asked)
        if row.size:
            point_margins = np.full(points.shape[:2], np.inf)
            point_margins[asked] = self.convention.sign * self._value(points[asked], beta, env[row], step[row])
            margins[near] = np.minimum(centre[near], point_margins.min(axis=1) - self.tolerance[step])
        return margins

    def decide(
        self, motion_states: np.ndarray, params: np.ndarray, policy: np.ndarray, threshold: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(actions (n, a), whether the policy's own action passed (n,), whether a clear path was
        found (n,): the policy's or a candidate's) for policy actions (n, a).

        The policy's action held over H is scored first (its centres, then where they are clear its
        whole disc); it passes if its path stays clear. Where
        it does not, every candidate path is scored (one query for all such envs) and the safe
        candidate whose first action is nearest the policy's is taken, else the candidate with the
        largest worst margin, and the row has no clear path (the filter reports ``no_safe_action``)."""
        policy = np.asarray(policy, dtype=np.float64)
        beta = self._beta(motion_states, params)
        near = self._within_reach(motion_states, beta)
        if not near.all():  # the rest pass untouched: no path of theirs can touch the tube's ball
            actions, policy_safe = policy.copy(), np.ones(len(policy), dtype=bool)
            clear = np.ones(len(policy), dtype=bool)
            rows = np.flatnonzero(near)
            if rows.size:
                actions[rows], policy_safe[rows], clear[rows] = self._decide(
                    motion_states[rows], beta.take(rows), policy[rows], threshold
                )
            return actions, policy_safe, clear
        return self._decide(motion_states, beta, policy, threshold)

    def _within_reach(self, motion_states: np.ndarray, beta: _Beta) -> np.ndarray:
        """(n,): whether some path of the agent's might bring its disc into the tube's ball: the
        point of step k lies within ``max_speed`` · t_k of the agent, so a row whose agent is
        further than that plus r from the ball at every checked time cannot (all True where the
        system declares no ball). Rows that cannot would score +inf everywhere: they pass."""
        ball = beta.ball
        if ball is None:
            return np.ones(len(motion_states), dtype=bool)
        dimension = ball[0].shape[1]
        distance = _norm(motion_states[:, :dimension] - ball[0])
        return np.any(distance[:, None] <= ball[1] + self._agent_reach, axis=1) | self.near_workspace_edge(
            motion_states
        )

    def near_workspace_edge(self, motion_states: np.ndarray) -> np.ndarray:
        """(n,): whether some path of the agent's might leave the workspace within H (the agent moves
        at most ``max_speed``); all False where the env declares none."""
        if self.workspace is None:
            return np.zeros(len(motion_states), dtype=bool)
        low, high = self.workspace
        position = motion_states[:, : len(low)]
        room = np.minimum(position - low, high - position).min(axis=1)
        return room <= self.motion.max_speed * float(self.times[-1])

    def _decide(self, motion_states: np.ndarray, beta: _Beta, policy: np.ndarray, threshold: float):
        """(actions, policy passed, clear path found) of the rows, keeping the agent in the
        workspace. Where no path inside it is clear, the choice ignores the workspace (a clear path
        that leaves it, else the largest worst margin: leaving ends the episode, a collision is
        worse), and the row still reports no clear path."""
        actions, policy_safe, found = self._decide_within(motion_states, beta, policy, threshold, True)
        trapped = np.flatnonzero(~found)
        if self.workspace is not None and trapped.size:
            actions[trapped] = self._decide_within(
                motion_states[trapped], beta.take(trapped), policy[trapped], threshold, False
            )[0]
        return actions, policy_safe, found

    def _decide_within(self, motion_states, beta: _Beta, policy, threshold: float, inside: bool):
        held = np.repeat(policy[:, None, None, :], self.steps, axis=2)  # (n, 1, S, a)
        centres = self._centres(motion_states, held)
        # the disc's margin is at most its centre's: a path whose centre fails needs no ring
        centre = self._centre_margins(centres, beta, inside)
        policy_safe = centre.min(axis=(1, 2)) > threshold
        clear = np.flatnonzero(policy_safe)
        if clear.size:
            disc = self._disc_margins(centres[clear], beta.take(clear), centre[clear])
            policy_safe[clear] = disc.min(axis=(1, 2)) > threshold
        actions, found = policy.copy(), policy_safe.copy()
        unsafe = np.flatnonzero(~policy_safe)
        if unsafe.size:  # the candidates, only where the policy's own path fails
            actions[unsafe], found[unsafe] = self._nearest_safe_candidates(
                motion_states[unsafe], beta.take(unsafe), policy[unsafe], threshold, inside=inside
            )
        return actions, policy_safe, found

    def _nearest_safe_candidates(
        self, motion_states, beta: _Beta, policy, threshold: float, shortlist: int = 3, inside: bool = True
    ):
        """(first actions (m, a), whether a clear candidate exists (m,)): of the candidate paths whose
        disc stays clear, the one starting nearest the policy's action; where none does, the one
        with the largest worst margin.

        The disc's margin is at most its centre's, so the centres of all candidates are scored first
        (a nineteenth of the points) and bound what the whole disc can give:
        1. the whole disc for the ``shortlist`` nearest candidates with a clear centre;
        2. where none of those is clear, for every other candidate with a clear centre;
        3. where still none is clear, for every candidate whose centre margin reaches the best disc
           margin found so far (no other can beat it), and the largest is taken.
        Each stage is one query for all rows that need it; the choice is the one scoring every
        candidate's whole disc would give."""
        count = len(self.paths)
        centres = self._centres(motion_states, self.paths[None])  # (m, P, C, d): broadcast over the rows
        point_centre = self._centre_margins(centres, beta, inside)  # (m, P, C)
        centre = point_centre.min(axis=2)
        distance = np.linalg.norm(self.paths[None, :, 0] - policy[:, None], axis=2)
        scores = np.full((len(policy), count), np.nan)  # the whole disc's margin, where scored
        order = np.argsort(np.where(centre > threshold, distance, np.inf), axis=1, kind="stable")
        first = order[:, :shortlist]
        first_clear = np.take_along_axis(centre, first, axis=1) > threshold
        discs = (centres, point_centre, beta)
        self._score_discs(scores, discs, first, first_clear)
        # 2. the other candidates with a clear centre, where the shortlist has no clear disc
        clear = scores > threshold
        rest = order[:, shortlist:]
        need_rest = ~clear.any(axis=1)[:, None] & (np.take_along_axis(centre, rest, axis=1) > threshold)
        self._score_discs(scores, discs, rest, need_rest)
        clear = scores > threshold
        nearest = np.argmin(np.where(clear, distance, np.inf), axis=1)
        # 3. no clear disc: only a candidate whose centre reaches the best disc so far can be the largest
        missed = ~clear.any(axis=1)
        best = np.nanmax(np.where(np.isnan(scores), -np.inf, scores), axis=1)
        bound = missed[:, None] & np.isnan(scores) & (centre >= best[:, None])
        self._score_discs(scores, discs, np.broadcast_to(np.arange(count), centre.shape), bound)
        largest = np.argmax(np.where(np.isnan(scores), -np.inf, scores), axis=1)
        return self.paths[np.where(missed, largest, nearest), 0], ~missed

    def _score_discs(self, scores, discs: tuple, indices: np.ndarray, wanted: np.ndarray) -> None:
        """Fill ``scores[row, indices[row, j]]`` with the whole disc's worst margin where ``wanted``
        (both (m, J)): one query over the wanted (row, candidate) pairs. ``discs``: the candidates'
        points (m, P, C, d), their centre margins (m, P, C) and β."""
        row, column = np.nonzero(wanted)
        if not row.size:
            return
        centres, centre, beta = discs
        candidate = indices[row, column]
        margins = self._disc_margins(centres[row, candidate][:, None], beta.take(row), centre[row, candidate][:, None])
        scores[row, candidate] = margins.min(axis=(1, 2))

    def lipschitz(self) -> float:
        """L, a bound on ‖∇ₓV‖ (computed once): a quarter above the largest norm seen on 2,048
        random states, β and τ ≤ H of the model's system. The skip band and the ring test rest on it."""
        if self._lipschitz is None:
            system = self.query.system
            rng = np.random.default_rng(0)
            states = rng.uniform(system.state_low, system.state_high, (2048, system.state_dim))
            params = rng.uniform(system.beta_low, system.beta_high, (2048, system.beta_dim))
            tau = rng.uniform(0.0, self.times[-1], 2048)
            _, gradient = self.query.value_and_gradient(states, params, horizon=tau)
            self._lipschitz = 1.25 * float(np.max(np.linalg.norm(gradient, axis=1)))
        return self._lipschitz

    def skip_band(self, system: Any = None) -> float:
        """How far above the threshold the margin (V − r at the agent's point, τ = H) must be for the
        check to be skipped. Every tested point lies within r + ``max_speed`` · H of the agent and V
        falls by at most L per unit of distance (:meth:`lipschitz`), so the band is
        L (r + max_speed · H) − r plus the largest path tolerance. ``system``: unused (the query's)."""
        if self._skip_band is None:
            radius = float(self.convention.offset)
            reach = radius + self.motion.max_speed * float(self.times[-1])
            self._skip_band = self.lipschitz() * reach - radius + float(self.tolerance.max())
        return self._skip_band


def _norm(offsets: np.ndarray) -> np.ndarray:
    """‖·‖ over the last axis, as ``np.linalg.norm`` computes it (√ of the summed squares), without its overhead."""
    return np.sqrt(np.square(offsets).sum(axis=-1))


def disc_points(radius: float) -> np.ndarray:
    """(19, 2): the centre, 6 points at radius/2 and 12 at radius: where the agent's disc is tested."""
    inner = np.linspace(0, 2 * np.pi, 6, endpoint=False) + np.pi / 6
    outer = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = lambda angles, size: size * np.stack([np.cos(angles), np.sin(angles)], axis=1)  # noqa: E731
    return np.concatenate([np.zeros((1, 2)), ring(inner, radius / 2), ring(outer, radius)])


def path_tolerance(value_function: Any, times: np.ndarray) -> np.ndarray:
    """The margin a point of the agent's disc must keep beyond the threshold at each time-to-go: the
    model's measured ``validation.path_tolerance`` (the largest V it gives a position the human
    reaches by τ, a quarter more), interpolated; zero where the model has none."""
    record = (getattr(value_function, "metadata", {}) or {}).get("validation", {}).get("path_tolerance")
    if record is None:
        return np.zeros_like(times)
    return np.interp(times, record["times"], record["tolerance"])
