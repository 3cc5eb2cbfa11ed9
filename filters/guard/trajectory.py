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
distance (benchmarks/human_robot_path_tolerance.py finds V − r up to 0.86 at points r from a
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
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["TrajectoryCheck"]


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
    ):
        """``query``: the value function view the filter queries (options set); ``horizon``: H (s);
        ``check_every``: check the path at every this many env steps (and always at its end);
        ``tube_ball``: the system's ``tube_ball(params, tau)`` where it declares one (a ball that
        holds the tube at each τ), so that path points outside it are clear without a query."""
        self.query = query
        self.tube_ball = tube_ball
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
        self._skip_band: float | None = None

    def worst_margins(
        self, motion_states: np.ndarray, params: np.ndarray, actions: np.ndarray, disc: np.ndarray | None = None
    ) -> np.ndarray:
        """(n, K): the lowest margin of the agent's disc along each path of actions (n, K, S, a),
        less the tolerance at each point's time-to-go; one network query. ``disc``: the offsets
        tested round each point (all of :attr:`disc` by default)."""
        disc = self.disc if disc is None else disc
        n, k = actions.shape[:2]
        centres = self.motion.predict(motion_states, actions)[:, :, self.checked]  # (n, K, C, d)
        margins = np.full(centres.shape[:3], np.inf)
        # the ball bounds a tube to keep out of: a disc point outside it is clear without a query
        ball = self.tube_ball(params, self.times) if self.tube_ball is not None and self.convention.sign > 0 else None
        if ball is None:
            near = np.ones(centres.shape[:3], dtype=bool)
        else:  # the disc round a point more than its radius outside the ball misses the tube
            distance = np.linalg.norm(centres - ball[0][:, None, None, :], axis=-1)
            near = distance <= ball[1][:, None, :] + self.convention.offset
        env, _, step = np.nonzero(near)
        if env.size:
            points = centres[near][:, None, :] + disc  # (m, R, d)
            if ball is None:
                asked = np.ones(points.shape[:2], dtype=bool)
            else:
                asked = np.linalg.norm(points - ball[0][env][:, None, :], axis=-1) <= ball[1][env, step][:, None]
            row, _ = np.nonzero(asked)
            point_margins = np.full(points.shape[:2], np.inf)
            if row.size:
                values = self.query.value(points[asked], params[env[row]], horizon=self.times[step[row]])
                point_margins[asked] = self.convention.sign * values
            margins[near] = point_margins.min(axis=1) - self.tolerance[step]
        return margins.min(axis=2)

    def decide(
        self, motion_states: np.ndarray, params: np.ndarray, policy: np.ndarray, threshold: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(actions (n, a), whether the policy's own action passed (n,)) for policy actions (n, a).

        The policy's action held over H is scored first (its centres, then where they are clear its
        whole disc); it passes if its path stays clear. Where
        it does not, every candidate path is scored (one query for all such envs) and the safe
        candidate whose first action is nearest the policy's is taken, else the candidate with the
        largest worst margin."""
        policy = np.asarray(policy, dtype=np.float64)
        held = np.broadcast_to(policy[:, None, None, :], (len(policy), 1, self.steps, policy.shape[1]))
        # the disc's margin is at most its centre's: a path whose centre fails needs no ring
        policy_safe = self.worst_margins(motion_states, params, held, self.disc[:1])[:, 0] > threshold
        centre_clear = np.flatnonzero(policy_safe)
        if centre_clear.size:
            disc = self.worst_margins(motion_states[centre_clear], params[centre_clear], held[centre_clear])
            policy_safe[centre_clear] = disc[:, 0] > threshold
        actions = policy.copy()
        unsafe = np.flatnonzero(~policy_safe)
        if unsafe.size:  # the candidates, only where the policy's own path fails
            actions[unsafe] = self._nearest_safe_candidates(
                motion_states[unsafe], params[unsafe], policy[unsafe], threshold
            )
        return actions, policy_safe

    def _nearest_safe_candidates(self, motion_states, params, policy, threshold: float, shortlist: int = 3):
        """First actions (m, a): of the candidate paths whose disc stays clear, the one starting
        nearest the policy's action; where none does, the one with the largest worst margin.

        The disc's margin is at most its centre's, so the centres of all candidates are scored first
        (a nineteenth of the points) and bound what the whole disc can give:
        1. the whole disc for the ``shortlist`` nearest candidates with a clear centre;
        2. where none of those is clear, for every other candidate with a clear centre;
        3. where still none is clear, for every candidate whose centre margin reaches the best disc
           margin found so far (no other can beat it), and the largest is taken.
        Each stage is one query for all rows that need it; the choice is the one scoring every
        candidate's whole disc would give."""
        count = len(self.paths)
        centre = self.worst_margins(motion_states, params, self._candidates(len(policy)), self.disc[:1])  # (m, P)
        distance = np.linalg.norm(self.paths[None, :, 0] - policy[:, None], axis=2)
        scores = np.full((len(policy), count), np.nan)  # the whole disc's margin, where scored
        order = np.argsort(np.where(centre > threshold, distance, np.inf), axis=1, kind="stable")
        first = order[:, :shortlist]
        first_clear = np.take_along_axis(centre, first, axis=1) > threshold
        self._score_discs(scores, motion_states, params, first, first_clear)
        # 2. the other candidates with a clear centre, where the shortlist has no clear disc
        clear = scores > threshold
        rest = order[:, shortlist:]
        need_rest = ~clear.any(axis=1)[:, None] & (np.take_along_axis(centre, rest, axis=1) > threshold)
        self._score_discs(scores, motion_states, params, rest, need_rest)
        clear = scores > threshold
        nearest = np.argmin(np.where(clear, distance, np.inf), axis=1)
        # 3. no clear disc: only a candidate whose centre reaches the best disc so far can be the largest
        missed = ~clear.any(axis=1)
        best = np.nanmax(np.where(np.isnan(scores), -np.inf, scores), axis=1)
        bound = missed[:, None] & np.isnan(scores) & (centre >= best[:, None])
        self._score_discs(scores, motion_states, params, np.broadcast_to(np.arange(count), centre.shape), bound)
        largest = np.argmax(np.where(np.isnan(scores), -np.inf, scores), axis=1)
        return self.paths[np.where(missed, largest, nearest), 0]

    def _candidates(self, rows: int) -> np.ndarray:
        return np.broadcast_to(self.paths[None], (rows, *self.paths.shape))

    def _score_discs(self, scores, motion_states, params, indices: np.ndarray, wanted: np.ndarray) -> None:
        """Fill ``scores[row, indices[row, j]]`` with the whole disc's worst margin where ``wanted``
        (both (m, J)): one query over the wanted (row, candidate) pairs."""
        row, column = np.nonzero(wanted)
        if not row.size:
            return
        candidate = indices[row, column]
        paths = self.paths[candidate][:, None]  # (w, 1, S, a): one path per pair
        scores[row, candidate] = self.worst_margins(motion_states[row], params[row], paths)[:, 0]

    def skip_band(self, system: Any) -> float:
        """How far above the threshold the margin (V − r at the agent's point, τ = H) must be for the
        check to be skipped (computed once). Every tested point lies within r + ``max_speed`` · H of
        the agent and V falls by at most L per unit of distance (L: a quarter above the largest
        ‖∇ₓV‖ seen on 2,048 random states, β and τ), so the band is L (r + max_speed · H) − r plus the
        largest path tolerance."""
        if self._skip_band is None:
            rng = np.random.default_rng(0)
            states = rng.uniform(system.state_low, system.state_high, (2048, system.state_dim))
            params = rng.uniform(system.param_low, system.param_high, (2048, system.param_dim))
            tau = rng.uniform(0.0, self.times[-1], 2048)
            _, gradient = self.query.value_and_gradient(states, params, horizon=tau)
            lipschitz = 1.25 * float(np.max(np.linalg.norm(gradient, axis=1)))
            radius = float(self.convention.offset)
            reach = radius + self.motion.max_speed * float(self.times[-1])
            self._skip_band = lipschitz * reach - radius + float(self.tolerance.max())
        return self._skip_band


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
