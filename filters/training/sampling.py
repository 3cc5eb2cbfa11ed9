"""Where training samples the HJI residual: states, β and time-to-go τ for each batch.

States, β and τ are drawn uniformly in their bounds, with optional shares drawn where the tube
lives (near the target, in a box of states and β), uniformly in the network's reading of β, and
around the last batch's points of largest residual. τ follows a curriculum that grows the sampled
range from 0 to the horizon, so the solution is learned outwards from the boundary condition.

In data-parallel training each rank draws its share of the global batch (:func:`rank_share`) from
its own generator: of the uniform samples and of the focus points, which are the same global
list on every rank; in a world of one the share is the whole batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from filters.training.settings import TrainConfig
from safe_envs.systems import ControlAffineSystem

Box = tuple[np.ndarray, np.ndarray]
# the (state, τ, β) of the last batch's points of largest residual, worst first
FocusPoints = tuple[torch.Tensor, torch.Tensor, torch.Tensor]


def rank_share(count: int, rank: int, world_size: int) -> slice:
    """Rank ``rank``'s part of ``count`` items split in ``world_size`` contiguous parts, the first
    ``count % world_size`` parts one longer (all of them in a world of one)."""
    base, extra = divmod(count, world_size)
    start = rank * base + min(rank, extra)
    return slice(start, start + base + (rank < extra))


def sample_uniform(low: np.ndarray, high: np.ndarray, count: int, generator: torch.Generator, device) -> torch.Tensor:
    """Uniform samples in a box, shape (count, len(low))."""
    low_t = torch.tensor(np.asarray(low), dtype=torch.float32, device=device)
    high_t = torch.tensor(np.asarray(high), dtype=torch.float32, device=device)
    unit = torch.rand(count, len(low), generator=generator, device=device)
    return low_t + unit * (high_t - low_t)


def _option_box(config: TrainConfig, name: str, outer: Box, names: tuple[str, ...], outer_name: str) -> Box:
    """The configured [low, high] box ``name`` cut to ``outer`` (``outer`` itself when the box is
    empty); a box of the wrong shape, or one that misses ``outer``, is refused by name."""
    box = getattr(config, name)
    if not box:
        return outer
    low, high = (np.asarray(bound, float) for bound in box)
    if low.shape != outer[0].shape or high.shape != outer[0].shape:
        raise ValueError(
            f"training option {name} must be [low, high] with {len(outer[0])} entries each ({names}), got {box!r}"
        )
    low, high = np.maximum(low, outer[0]), np.minimum(high, outer[1])
    if not np.all(low < high):
        raise ValueError(f"training option {name} {box!r} misses {outer_name}")
    return low, high


@dataclass(frozen=True)
class SamplingBounds:
    """The boxes a configuration samples from, checked against the system's shapes."""

    params: Box  # the β range: the system's, widened by param_margin
    near_state: Box | None  # the states near_state_fraction draws from, cut to the state box (None: none)
    near_params: Box  # the β the near_state_fraction samples draw from: near_param_box cut to ``params``

    @classmethod
    def of(cls, system: ControlAffineSystem, config: TrainConfig) -> SamplingBounds:
        """The bounds of ``config`` for ``system``; ValueError, naming the option, for a margin or box
        of the wrong shape (so that a run fails when it is made, not mid-run)."""
        low, high = np.asarray(system.beta_low, float), np.asarray(system.beta_high, float)
        margin = np.asarray(config.param_margin, float)
        if margin.ndim and margin.shape != low.shape:
            raise ValueError(
                f"training option param_margin has {margin.size} entries; {system.name} has "
                f"{low.size} parameters {system.beta_names}"
            )
        widening = margin * (high - low)
        params = low - widening, high + widening
        if np.any(widening > 0):
            _refuse_empty_input_sets(system, params)
        near_state = None
        if config.near_state_fraction:
            state_box = np.asarray(system.state_low, float), np.asarray(system.state_high, float)
            near_state = _option_box(config, "near_state_box", state_box, system.state_names, "the state box")
        near_params = _option_box(config, "near_param_box", params, system.beta_names, "the β range")
        return cls(params, near_state, near_params)


#: states and β drawn to check that the input sets stay non-empty over the widened β range
INPUT_SET_CHECK_SAMPLES = 4_096


def _refuse_empty_input_sets(system: ControlAffineSystem, params: Box) -> None:
    """ValueError where ``param_margin`` widens β to values at which an input set is empty.

    The sets are functions of (x, β) written for the system's β range; beyond it a bound can
    cross (|d| ≤ β at β < 0), and training there would fit the HJI residual of a game without
    inputs. Checked at the widened range's corners and at random (x, β) of it, seeded, so a run
    fails when it is made.
    """
    low, high = (np.asarray(bound, float) for bound in params)
    generator = np.random.default_rng(0)
    drawn = generator.uniform(low, high, (INPUT_SET_CHECK_SAMPLES, len(low)))
    if len(low) <= 12:  # every corner (4,096 at most), where a bound linear in β is extreme
        corners = np.array(np.meshgrid(*zip(low, high, strict=True), indexing="ij")).reshape(len(low), -1).T
        drawn = np.concatenate([corners, drawn])
    betas = drawn
    states = generator.uniform(system.state_low, system.state_high, (len(betas), system.state_dim))
    for kind, input_set in (("control", system.control_set), ("disturbance", system.disturbance_set)):
        if input_set is None:
            continue
        empty = np.asarray(input_set.empty_at(states, betas))
        if np.any(empty):
            worst = betas[np.flatnonzero(empty)[0]]
            raise ValueError(
                f"training option param_margin widens β to [{low.tolist()}, {high.tolist()}], where {system.name}'s "
                f"{kind} set is empty (e.g. at β = {worst.tolist()}); lower param_margin so that β stays where "
                "the input sets are defined"
            )


class BatchSampler:
    """Draws one rank's share of the training batches of a run from its generator (whose state
    the checkpoint keeps); ``rank`` 0 of a ``world_size`` of one draws the whole batch."""

    def __init__(
        self,
        system: ControlAffineSystem,
        config: TrainConfig,
        bounds: SamplingBounds,
        generator: torch.Generator,
        device: torch.device,
        rank: int = 0,
        world_size: int = 1,
        tau_offset: float = 0.0,
    ):
        self.system = system
        # after a terminal model of horizon T1 (time-marching), τ is drawn from [T1, T] only: below
        # T1 the network answers by the terminal model and has nothing to learn
        self.tau_offset = float(tau_offset)
        self.config = config
        self.bounds = bounds
        self.generator = generator
        self.device = device
        self.rank = rank
        self.world_size = world_size

    def tau_max(self, step: int) -> float:
        """Upper end of the sampled time-to-go: grows linearly to (1 + horizon_margin)·T, then stays
        (from T1 to T1 + (1 + horizon_margin)·(T − T1) after a terminal model of horizon T1)."""
        curriculum = max(1, int(self.config.curriculum_fraction * self.config.steps))
        span = self.system.horizon - self.tau_offset
        return self.tau_offset + span * (1 + self.config.horizon_margin) * min(1.0, (step + 1) / curriculum)

    def sample_batch(self, step: int, focus: FocusPoints | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """This rank's share of uniform samples, plus (with ``focus_fraction``) its share of jittered
        copies of ``focus``, the last batch's points of largest residual, where the fit is worst
        (residual-based adaptive refinement)."""
        n = self.config.batch_size
        n_focus = int(self.config.focus_fraction * n) if focus is not None else 0
        spread = rank_share(n - n_focus, self.rank, self.world_size)
        state, tau, params = self._spread_samples(spread.stop - spread.start, step)
        mine = rank_share(n_focus, self.rank, self.world_size)
        if mine.stop > mine.start:
            focus_state, focus_tau, focus_params = self._around_focus(focus, mine, step)
            state = torch.cat([state, focus_state])
            params = torch.cat([params, focus_params])
            tau = torch.cat([tau, focus_tau])
        return state, tau, params

    def _spread_samples(self, count: int, step: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``count`` samples over the whole box, the near-target and near-state shares first."""
        state = sample_uniform(self.system.state_low, self.system.state_high, count, self.generator, self.device)
        beta_low, beta_high = self.bounds.params
        params = self._sample_params(count, beta_low, beta_high)
        n_near = int(self.config.near_target_fraction * count)
        if n_near:
            state[:n_near], params[:n_near] = self._sample_near_target(n_near, beta_low, beta_high)
        n_near_state = int(self.config.near_state_fraction * count)
        if n_near_state:
            near = slice(n_near, n_near + n_near_state)
            state[near], params[near] = self._sample_near_target(
                n_near_state, *self.bounds.near_params, self.bounds.near_state
            )
        span = self.tau_max(step) - self.tau_offset
        tau = torch.rand(count, generator=self.generator, device=self.device) * span
        if n_near_state and self.config.near_tau_max:
            tau[near] *= min(1.0, self.config.near_tau_max / span)
        if self.tau_offset:
            tau += self.tau_offset
        return state, tau, params

    def _around_focus(
        self, focus: FocusPoints, points: slice, step: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Jittered copies of the focus ``points``, held to the sampled box and τ range."""
        focus_state, focus_tau, focus_params = (t[points] for t in focus)
        count = len(focus_tau)
        state = self._jitter(focus_state, self.system.state_low, self.system.state_high)
        params = self._jitter(focus_params, *self.bounds.params)
        spread = self.config.focus_noise * self.system.horizon
        noise = torch.randn(count, generator=self.generator, device=self.device) * spread
        tau = (focus_tau + noise).clamp(self.tau_offset, self.tau_max(step))
        return state, tau, params

    def _sample_near_target(
        self, count: int, beta_low: np.ndarray, beta_high: np.ndarray, state_bounds: Box | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` uniform (state, β) pairs conditioned on l(x; β) ≤ near_target_level (states
        from ``state_bounds``, the whole state box by default)."""
        state_low, state_high = state_bounds or (self.system.state_low, self.system.state_high)
        states, params, found, drawn = [], [], 0, 0
        while found < count:
            state = sample_uniform(state_low, state_high, 4 * count, self.generator, self.device)
            param = self._sample_params(4 * count, beta_low, beta_high)
            keep = self.system.terminal_value(state, param) <= self.config.near_target_level
            # the share of β drawn even in the network's reading comes from the whole range: hold it to the box
            low_t, high_t = (
                torch.as_tensor(bound, dtype=param.dtype, device=param.device) for bound in (beta_low, beta_high)
            )
            keep &= ((param >= low_t) & (param <= high_t)).all(dim=-1)
            states.append(state[keep])
            params.append(param[keep])
            found, drawn = found + int(keep.sum()), drawn + 4 * count
            if drawn > 1000 * count and found < count:
                raise RuntimeError(
                    f"near-target sampling accepted {found} of {drawn} draws: l <= "
                    f"{self.config.near_target_level} is too small a part of the box; raise near_target_level"
                )
        return torch.cat(states)[:count], torch.cat(params)[:count]

    def _sample_params(self, count: int, beta_low: np.ndarray, beta_high: np.ndarray) -> torch.Tensor:
        """β uniform over the (widened) box, ``encoded_param_fraction`` of it uniform over the
        network's reading of β instead (over the unwidened range: beyond it the reading is clipped)."""
        params = sample_uniform(beta_low, beta_high, count, self.generator, self.device)
        encoded = int(round(self.config.encoded_param_fraction * count))
        if encoded:
            bounds = np.asarray(self.system.network_param_bounds, float)  # the leading ("system") features
            readings = sample_uniform(bounds[:, 0], bounds[:, 1], encoded, self.generator, self.device)
            params[:encoded] = self.system.params_from_network(readings)
        return params

    def _jitter(self, points: torch.Tensor, low: np.ndarray, high: np.ndarray) -> torch.Tensor:
        """``points`` moved by Gaussian noise of ``focus_noise`` times the box's width, held to the box."""
        low_t = torch.tensor(np.asarray(low), dtype=points.dtype, device=points.device)
        high_t = torch.tensor(np.asarray(high), dtype=points.dtype, device=points.device)
        noise = torch.randn(points.shape, generator=self.generator, device=points.device)
        return torch.minimum(torch.maximum(points + noise * self.config.focus_noise * (high_t - low_t), low_t), high_t)
