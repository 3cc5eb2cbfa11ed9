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

    def __init__(self, query: Any, convention: Any, motion_model: Any, horizon: float, check_every: int = 1):
        """``query``: the value function view the filter queries (options set); ``horizon``: H (s);
        ``check_every``: check the path at every this many env steps (and always at its end)."""
        self.query = query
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
        points = self.motion.predict(motion_states, actions)[:, :, self.checked]  # (n, K, C, d)
        checked, ring = len(self.checked), len(disc)
        points = points[..., None, :] + disc  # (n, K, C, R, d)
        per_env = k * checked * ring
        tau = np.broadcast_to(self.times[None, :, None], (n * k, checked, ring)).reshape(-1)
        beta = np.repeat(params, per_env, axis=0)
        values = self.query.value(points.reshape(n * per_env, -1), beta, horizon=tau).reshape(n, k, checked, ring)
        margins = self.convention.sign * values.min(axis=3) if self.convention.sign > 0 else -values.max(axis=3)
        return (margins - self.tolerance).min(axis=2)

    def decide(
        self, motion_states: np.ndarray, params: np.ndarray, policy: np.ndarray, threshold: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """(actions (n, a), whether the policy's own action passed (n,)) for policy actions (n, a).

        The policy's action held over H is scored first; it passes if its path stays clear. Where
        it does not, every candidate path is scored (one query for all such envs) and the safe
        candidate whose first action is nearest the policy's is taken, else the candidate with the
        largest worst margin."""
        policy = np.asarray(policy, dtype=np.float64)
        held = np.broadcast_to(policy[:, None, None, :], (len(policy), 1, self.steps, policy.shape[1]))
        policy_safe = self.worst_margins(motion_states, params, held)[:, 0] > threshold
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

        A path whose centre meets the tube cannot be clear, so the centres of all candidates are
        scored first (a nineteenth of the points); the whole disc then only for the ``shortlist``
        nearest survivors, and for every candidate only in rows where none of those is clear."""
        rows = np.arange(len(policy))
        candidates = np.broadcast_to(self.paths[None], (len(policy), *self.paths.shape))
        centre = self.worst_margins(motion_states, params, candidates, self.disc[:1])  # (m, P), ≥ the disc's
        distance = np.linalg.norm(self.paths[None, :, 0] - policy[:, None], axis=2)
        order = np.argsort(np.where(centre > threshold, distance, np.inf), axis=1, kind="stable")[:, :shortlist]
        scores = self.worst_margins(motion_states, params, self.paths[order])  # (m, L)
        clear = (scores > threshold) & (centre[rows[:, None], order] > threshold)
        chosen = order[rows, np.argmax(clear, axis=1)]
        missed = np.flatnonzero(~clear.any(axis=1))
        if missed.size:
            every = self.worst_margins(motion_states[missed], params[missed], candidates[missed])  # (k, P)
            safe = every > threshold
            nearest = np.argmin(np.where(safe, distance[missed], np.inf), axis=1)
            chosen[missed] = np.where(safe.any(axis=1), nearest, np.argmax(every, axis=1))
        return self.paths[chosen, 0]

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
