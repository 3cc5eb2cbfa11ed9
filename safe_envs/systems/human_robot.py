"""Human forward reachable tube for human–robot interaction; β = the human's position and our confidence.

The human walks at speed v_H with heading u_H ~ von Mises(u_H*, κ), u_H* pointing from the
human to its goal. The robot keeps a belief b = P(κ = κ_high | observed headings) over two
hypotheses; the human's input set is the arc of headings that holds 95 % of the mixture's
probability mass, centred on the direction to the goal *from the current point*.

The FRT is computed as a BRT of the time-reversed human dynamics ṗ = −v (v in the arc) from
the disc of radius r0 around the human's current position p_H, with the input trying to
reach. V(p, τ; p_H, b) ≤ 0: starting at p_H, the human can be at p within time τ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from array_api_compat import device as array_device

from safe_envs.systems.base import Array, ControlAffineSystem
from safe_envs.systems.sets import HeadingArc
from safe_envs.systems.xp import array_namespace

HUMAN_SPEED = 0.6
HUMAN_GOAL = (1.8, 0.0)
CONFIDENCE_LOW = 0.1
CONFIDENCE_HIGH = 10.0
PREDICTION_MASS = 0.95
INITIAL_RADIUS = 0.1


@lru_cache(maxsize=64)
def _von_mises_normalizer(concentration: float) -> float:
    """2π I0(κ), cached: the belief update asks for the same two κ every step, and I0 costs ~0.5 ms."""
    return float(2 * math.pi * np.i0(concentration))


def von_mises_density(offset: np.ndarray, concentration: float) -> np.ndarray:
    """Density of the von Mises distribution centred at 0."""
    return np.exp(concentration * np.cos(offset)) / _von_mises_normalizer(float(concentration))


@lru_cache(maxsize=16)
def arc_half_width_table(
    confidence_low: float = CONFIDENCE_LOW,
    confidence_high: float = CONFIDENCE_HIGH,
    prediction_mass: float = PREDICTION_MASS,
    points: int = 257,
) -> tuple[np.ndarray, np.ndarray]:
    """(beliefs, w(b)): half-width of the central interval holding ``prediction_mass`` of the mixture."""
    offsets = np.linspace(0.0, math.pi, 20001)
    step = offsets[1] - offsets[0]

    def central_mass(concentration: float) -> np.ndarray:
        density = von_mises_density(offsets, concentration)
        # mass in [−w, w] = 2 ∫_0^w density (trapezoid rule, cumulative)
        return 2 * np.concatenate([[0.0], np.cumsum((density[1:] + density[:-1]) * step / 2)])

    low, high = central_mass(confidence_low), central_mass(confidence_high)
    beliefs = np.linspace(0.0, 1.0, points)
    mixture = beliefs[:, None] * high[None, :] + (1 - beliefs[:, None]) * low[None, :]
    widths = np.array([np.interp(prediction_mass, row, offsets) for row in mixture])
    return beliefs, widths


def arc_half_width(belief: Array, table: tuple[np.ndarray, np.ndarray] | None = None) -> Array:
    """w(b): half-width (rad) of the human's predicted heading interval, piecewise linear in b."""
    beliefs, widths = arc_half_width_table() if table is None else table
    if type(belief) is np.ndarray and belief.size == 1 and belief.dtype == np.float64:
        # one belief (a single env's step): the same float64 operations on Python floats, a tenth of the cost
        position = min(max(float(belief.reshape(-1)[0]), 0.0), 1.0) * (len(beliefs) - 1)
        index = int(min(max(math.floor(position), 0), len(beliefs) - 2))
        left, right = float(widths[index]), float(widths[index + 1])
        return np.full(belief.shape, left + (position - index) * (right - left))
    if type(belief) is np.ndarray:  # the filter's per-query path: the same operations, without the namespace
        position = np.minimum(np.maximum(belief, 0.0), 1.0) * (len(beliefs) - 1)
        index = np.minimum(np.maximum(np.floor(position), 0), len(beliefs) - 2).astype(np.int32)
        fraction = position - index.astype(belief.dtype)
        left, right = widths.astype(belief.dtype, copy=False)[index], widths.astype(belief.dtype, copy=False)[index + 1]
        return left + fraction * (right - left)
    xp = array_namespace(belief)
    values = xp.asarray(widths, dtype=belief.dtype, device=array_device(belief))
    position = xp.clip(belief, 0.0, 1.0) * (len(beliefs) - 1)
    index = xp.astype(xp.clip(xp.floor(position), 0, len(beliefs) - 2), xp.int32)
    fraction = position - xp.astype(index, belief.dtype)
    flat_index = xp.reshape(index, (-1,))
    left = xp.reshape(xp.take(values, flat_index, axis=0), index.shape)
    right = xp.reshape(xp.take(values, flat_index + 1, axis=0), index.shape)
    return left + fraction * (right - left)


def update_belief(
    belief: float,
    observed_heading: float,
    goal_heading: float,
    confidence_low: float = CONFIDENCE_LOW,
    confidence_high: float = CONFIDENCE_HIGH,
) -> float:
    """One Bayesian update of b = P(κ_high) from an observed human heading."""
    offset = observed_heading - goal_heading
    like_high = von_mises_density(np.asarray(offset), confidence_high)
    like_low = von_mises_density(np.asarray(offset), confidence_low)
    evidence = belief * like_high + (1 - belief) * like_low
    return float(belief * like_high / evidence)


@lru_cache(maxsize=16)
def _lowest_belief_table(
    confidence_low: float, confidence_high: float, prediction_mass: float, steps: int, points: int = 4097
) -> np.ndarray:
    """b_k on a grid of b_0 ∈ [0, 1]: ``steps`` updates, each at the arc's edge of the current belief."""
    table = arc_half_width_table(confidence_low, confidence_high, prediction_mass)
    belief = np.linspace(0.0, 1.0, points)
    for _ in range(steps):
        offset = arc_half_width(belief, table)
        like_high = von_mises_density(offset, confidence_high)
        like_low = von_mises_density(offset, confidence_low)
        belief = belief * like_high / (belief * like_high + (1 - belief) * like_low)
    if np.any(np.diff(belief) < 0):
        raise AssertionError("the lowest reachable belief must rise with the belief it starts from")
    belief.flags.writeable = False
    return belief


@dataclass(eq=False)
class HumanFRT(ControlAffineSystem):
    """State (p_x, p_y): a point the human may reach. Params (h_x, h_y, b): human position, belief."""

    name = "human_robot"
    state_names = ("p_x", "p_y")
    beta_names = ("human_x", "human_y", "belief")
    control_names = ("human_velocity_x", "human_velocity_y")
    state_bounds = ((-2.0, 2.0), (-2.0, 2.0))
    beta_bounds = ((-2.0, 2.0), (-2.0, 2.0), (0.0, 1.0))
    nominal_beta = (0.0, 0.0, 1.0)
    horizon = 1.5
    problem = "reach"
    state_origins = ((0, 0), (1, 1))  # p read from p_H: the tube is a disc round the human that grows

    speed: float = HUMAN_SPEED
    goal: tuple[float, float] = HUMAN_GOAL
    initial_radius: float = INITIAL_RADIUS
    confidence_low: float = CONFIDENCE_LOW
    confidence_high: float = CONFIDENCE_HIGH
    prediction_mass: float = PREDICTION_MASS

    def __post_init__(self) -> None:
        self.goal = tuple(float(v) for v in self.goal)
        self.arc_table = arc_half_width_table(self.confidence_low, self.confidence_high, self.prediction_mass)
        self.control_set = HeadingArc(
            speed=self.speed,
            center_heading=self._center_heading,
            half_width=self.heading_half_width,
        )

    def _center_heading(self, state: Array, params: Array) -> Array:
        return self.goal_heading(state)

    def heading_half_width(self, state: Array, params: Array) -> Array:
        """w(b): half-width (rad) of the arc of headings the FRT predicts at the params' belief b
        (the state is not used: the arc's width depends on the belief alone)."""
        return arc_half_width(params[..., 2], self.arc_table)

    #: "system": (h_x, h_y, w(b)); "system_backward_reach": the same and max(0, −cos w), the
    #: backward reach of the arc, whose kink at w = 90° a smooth network would otherwise round
    network_encodings = ("system", "system_backward_reach")

    def network_params(self, params: Array, encoding: str = "system") -> Array:
        """(h_x, h_y, w(b)), and max(0, −cos w) with "system_backward_reach": V depends on the
        belief only through the arc's half-width w(b)."""
        self.check_network_encoding(encoding)
        xp = array_namespace(params)
        width = self.heading_half_width(params, params)[..., None]
        features = [params[..., :2], width]
        if encoding == "system_backward_reach":
            features.append(xp.clip(-xp.cos(width), 0.0, None))
        return xp.concat(features, axis=-1)

    def params_from_network(self, network_params: Array) -> Array:
        """(h_x, h_y, b) from (h_x, h_y, w): the belief whose arc half-width is w (w(b) falls strictly)."""
        xp = array_namespace(network_params)
        beliefs, widths = self.arc_table
        # w falls with b: search the reversed table, which rises
        on = {"dtype": network_params.dtype, "device": array_device(network_params)}
        rising = xp.asarray(widths[::-1].copy(), **on)
        rising_beliefs = xp.asarray(beliefs[::-1].copy(), **on)
        width = xp.clip(network_params[..., 2], rising[0], rising[-1])
        right = xp.clip(xp.searchsorted(rising, xp.reshape(width, (-1,))), 1, len(beliefs) - 1)
        left = right - 1
        take = lambda values, index: xp.reshape(xp.take(values, index, axis=0), width.shape)  # noqa: E731
        fraction = (width - take(rising, left)) / (take(rising, right) - take(rising, left))
        belief = take(rising_beliefs, left) + fraction * (take(rising_beliefs, right) - take(rising_beliefs, left))
        return xp.concat([network_params[..., :2], belief[..., None]], axis=-1)

    @property
    def network_param_bounds(self) -> tuple[tuple[float, float], ...]:
        widths = self.arc_table[1]
        return (*self.beta_bounds[:2], (float(widths.min()), float(widths.max())))

    def network_param_bounds_for(self, encoding: str) -> tuple[tuple[float, float], ...]:
        bounds = super().network_param_bounds_for(encoding)
        if encoding == "system_backward_reach":  # max(0, −cos w) rises with w
            low, high = (max(0.0, -math.cos(width)) for width in bounds[2])
            bounds = (*bounds, (low, high))
        return bounds

    def lowest_belief_within(self, belief: np.ndarray, steps: int) -> np.ndarray:
        """The lowest belief that ``steps`` headings in the predicted arc can produce from ``belief``.

        The likelihood ratio of the two hypotheses falls with the heading's offset from the goal
        direction, so one step's lowest update is at the arc's edge, offset w(b), whatever the
        position; ``steps`` such steps are its iterate. It rises with b (checked when the table is
        built), so the table's value at the grid point at or below b is a lower bound; the
        table has 4,097 points and the offset of each step is taken at the arc's exact edge.
        """
        table = _lowest_belief_table(self.confidence_low, self.confidence_high, self.prediction_mass, int(steps))
        points = len(table) - 1
        index = np.clip(np.floor(np.clip(np.asarray(belief, dtype=np.float64), 0.0, 1.0) * points), 0, points)
        return table[index.astype(np.int64)]

    def beta_within_reach_of_opponent(self, params: np.ndarray, steps: int) -> np.ndarray:
        """β with the belief the human can drive lowest within ``steps`` admitted headings: the arc
        widens as b falls (w(b) falls strictly), so its tube contains every reachable belief's."""
        params = np.asarray(params, dtype=np.float64)
        if steps <= 0:
            return params
        lowered = params.copy()
        lowered[..., 2] = np.minimum(params[..., 2], self.lowest_belief_within(params[..., 2], steps))
        return lowered

    def update_belief(self, belief: float, observed_heading: float, goal_heading: float) -> float:
        """One Bayesian update of b = P(κ_high) under this system's two hypotheses."""
        return update_belief(belief, observed_heading, goal_heading, self.confidence_low, self.confidence_high)

    def goal_heading(self, position: Array) -> Array:
        """Heading from a position to the human's goal."""
        xp = array_namespace(position)
        dx, dy = self.goal[0] - position[..., 0], self.goal[1] - position[..., 1]
        # at the goal itself the direction is undefined: nudge dx so that atan2 and its gradient stay finite
        at_goal = (xp.abs(dx) + xp.abs(dy)) < 1e-6
        return xp.atan2(dy, xp.where(at_goal, dx + 1e-6, dx))

    def drift(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        return xp.zeros_like(state)

    def control_matrix(self, state: Array, params: Array) -> Array:
        # Time-reversed human motion: ṗ = −v.
        xp = array_namespace(state)
        zero = xp.zeros_like(state[..., 0])
        return xp.stack([xp.stack([zero - 1.0, zero], axis=-1), xp.stack([zero, zero - 1.0], axis=-1)], axis=-2)

    def tube_ball(self, params: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A ball that holds the tube at each time-to-go: centres (N, 2) and radii (N, T) for β (N, p)
        and τ (T,). The human starts within ``initial_radius`` of β's position and walks at most
        ``speed``, so it cannot be further than initial_radius + speed · τ from there by τ, whatever
        the belief. A point outside this ball is outside the true tube; the trajectory check need
        not ask the network about it."""
        params = np.asarray(params, dtype=np.float64)
        radii = self.initial_radius + self.speed * np.asarray(tau, dtype=np.float64)
        return params[:, :2], np.repeat(radii.reshape(1, -1), len(params), axis=0)

    def target(self, state: Array, params: Array) -> Array:
        xp = array_namespace(state)
        # + 1e-12 under the root: a zero (not NaN) derivative at the human's position (l moved by ≤ 1e-6)
        offset_x, offset_y = state[..., 0] - params[..., 0], state[..., 1] - params[..., 1]
        return xp.sqrt(offset_x**2 + offset_y**2 + 1e-12) - self.initial_radius
