"""Falsify the human–robot closed loop: the robot under its filter against the human the model admits.

The falsifier of :mod:`filters.assurance.falsify` simulates the *tube's own system* (the human, its
velocity the agent's action), so it cannot test the loop the human–robot filter serves: a robot
steered by a policy, kept out of the human's FRT by the trajectory check. This module tests that
loop on the env itself:

- **the human** is the env's ``"external"`` walker: each step it heads at goal_heading + w(b)·s,
  where w(b) is the half-width of the FRT's arc of headings at the env's current belief and
  s ∈ [−1, 1] the adversary's input, so it ranges over exactly the headings the model admits; its
  off-goal headings lower the belief, as the env's update gives it;
- **the robot** is the goal-seeking policy (:func:`goal_seeking_turns`: it turns towards its goal
  with gain 3, saturated at ±2 rad/s, and knows nothing of the human) under the default filter
  (the trajectory check) in ``"adaptive"`` or ``"nominal"`` mode, or unfiltered (``"none"``: the
  check that the search finds collisions);
- **the search** is CEM per start (:class:`~filters.assurance.search.CrossEntropySearch`, the
  falsifier's own) over piecewise-constant sequences of s (``segments`` equal pieces of the
  episode): round one holds s ≡ +1, −1 and 0, bang-bang sequences and uniform ones; each later
  round samples a diagonal Gaussian refitted to the elite fraction of the lowest scores so far
  (at least 2 elites, standard deviations floored at 0.1), clipped to [−1, 1]. The score is the
  episode's smallest clearance ‖robot − human‖ − 0.3 m (a collision: ≤ 0), up to its end
  (collision, goal, leaving the workspace or the time limit);
- **the starts** (:class:`StartDistribution`) are reset options of the env drawn in the driver.

Every candidate of every start of a chunk is one row of the native vector env
(``gym.make_vec(..., vectorization_mode="vector_entry_point", walker="external")``) under
:class:`~filters.guard.vector_wrapper.SafetyFilterVectorWrapper`, so the filter's check is one
batched query per step for the whole chunk. Every random draw is keyed by the start's index (the
start itself and its search), so a start gets the same search in any chunk and on any backend
(:mod:`filters.assurance.backend`); a network's last bits may still depend on the batch it is
queried in, so a decision that sits exactly on the threshold could differ.

:func:`certify_robot_closed_loop` turns N falsified starts with k collisions into the binomial tail
bound of :func:`filters.assurance.statistics.binomial_tail_epsilon` (as
:func:`~filters.assurance.certificates.certify_closed_loop` does): with confidence 1 − β, at most a
fraction ε of starts from the distribution end in a collision against this adversary. It is stored
as ``robot_closed_loop_certification`` in the model's JSON
(``python -m filters.assurance.robot_falsify --starts N --write``).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments, using_backend
from filters.assurance.search import CrossEntropySearch, SearchSettings
from filters.assurance.statistics import binomial_tail_epsilon
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.value_function import ValueFunction, load_value_function

__all__ = [
    "MODES",
    "RobotFalsification",
    "RobotSearch",
    "StartDistribution",
    "certify_robot_closed_loop",
    "falsify_robot",
    "goal_seeking_turns",
]

ENV_ID = "ParamHumanRobot-v0"
#: the filter modes the search runs under ("none": the unfiltered robot)
MODES = ("adaptive", "nominal", "none")
#: the goal-seeking robot's gain (rad/s per rad of heading error) and turn-rate bound (rad/s)
GOAL_GAIN, GOAL_TURN_LIMIT = 3.0, 2.0
#: the smallest standard deviation of s a CEM refit keeps, so the search goes on exploring
MIN_STD = 0.1
#: the fewest elites a CEM refit keeps
MIN_ELITES = 2


def goal_seeking_turns(robot: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The goal-seeking robot's turn rates (N, 1) for poses (N, 3): gain 3 on the wrapped heading
    error to ``goal``, saturated at ±2 rad/s. It knows nothing of the human."""
    offset = np.asarray(goal, dtype=np.float64) - robot[:, :2]
    error = (np.arctan2(offset[:, 1], offset[:, 0]) - robot[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.clip(GOAL_GAIN * error, -GOAL_TURN_LIMIT, GOAL_TURN_LIMIT).astype(np.float32)[:, None]


@dataclass(frozen=True)
class StartDistribution:
    """Where episodes start: the env's reset options, drawn per start index.

    The robot at the env's ``robot_start`` plus uniform noise of ±``robot_noise`` (x, y, θ), the human
    at ``human_start`` plus ±``human_noise`` (the env's own reset noise, by default), and the initial
    belief uniform in [``belief_low``, ``belief_high``] (the env's default start is b = 0.9)."""

    robot_noise: tuple[float, float, float] = (0.1, 0.1, 0.15)
    human_noise: float = 0.05
    belief_low: float = 0.5
    belief_high: float = 0.99

    def draw(self, indices: np.ndarray, seed: int, env: Any) -> dict[str, np.ndarray]:
        """The options of the starts ``indices`` (M,): robot (M, 3), human (M, 2), belief (M,); each
        start's draw comes from a generator keyed by (seed, index) alone."""
        robot, human, belief = [], [], []
        for index in np.asarray(indices, dtype=np.int64):
            rng = np.random.default_rng([seed, 1, int(index)])
            noise = np.asarray(self.robot_noise)
            robot.append(np.asarray(env.robot_start) + rng.uniform(-noise, noise))
            human.append(np.asarray(env.human_start) + rng.uniform(-self.human_noise, self.human_noise, 2))
            belief.append(rng.uniform(self.belief_low, self.belief_high))
        return {"robot": np.array(robot), "human": np.array(human), "belief": np.array(belief)}

    def describe(self) -> str:
        x, y, theta = self.robot_noise
        return (
            f"the env's default crossing: robot at robot_start + U(±{x:g} m, ±{y:g} m, ±{theta:g} rad), human at "
            f"human_start + U(±{self.human_noise:g} m)², initial belief U[{self.belief_low:g}, {self.belief_high:g}]"
        )


@dataclass(frozen=True)
class RobotSearch:
    """The settings of one search (they travel to the backend's workers): the episode (``mode``,
    ``max_time``, ``dt``, ``starts``) and the CEM's :attr:`settings`, a
    :class:`~filters.assurance.search.SearchSettings` of ``segments``, ``samples``, ``rounds``,
    ``elite_fraction`` and ``seed`` (with the robot's floors: at least 2 elites, σ ≥ 0.1)."""

    mode: str = "adaptive"
    segments: int = 8
    samples: int = 12
    rounds: int = 3
    elite_fraction: float = 0.25
    seed: int = 0
    max_time: float = 8.0
    dt: float = 0.05
    starts: StartDistribution = field(default_factory=StartDistribution)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        _ = self.settings  # building the search's settings checks them, each error naming its field
        if self.samples < 4:
            raise ValueError(f"samples must be at least 4 (round one holds s = +1, −1, 0 and more), got {self.samples}")

    @property
    def settings(self) -> SearchSettings:
        """The CEM's settings."""
        return SearchSettings(
            samples=self.samples,
            rounds=self.rounds,
            segments=self.segments,
            elite_fraction=self.elite_fraction,
            min_elites=MIN_ELITES,
            min_std=MIN_STD,
            seed=self.seed,
        )

    @property
    def steps(self) -> int:
        return int(round(self.max_time / self.dt))

    @property
    def elite_count(self) -> int:
        return self.settings.elite_count

    def adversary(self) -> str:
        return (
            "falsifier: CEM over the human's admitted headings (s ∈ [−1,1] of the arc at the current belief), "
            f"{self.segments} segments x {self.samples} samples x {self.rounds} rounds"
        )


@dataclass
class RobotFalsification:
    """The worst case found per start (N,), in start order."""

    indices: np.ndarray
    min_clearance: np.ndarray
    #: the worst sequence of s found per start (N, segments)
    worst_inputs: np.ndarray
    #: whether the worst episode ended on the robot's goal, or with the robot out of the workspace
    goal_reached: np.ndarray
    out_of_bounds: np.ndarray
    #: the lowest clearance after each round (rounds, N): CEM's progress
    worst_by_round: np.ndarray
    seconds: float = 0.0

    @property
    def collided(self) -> np.ndarray:
        """Whether the worst episode collides: clearance ≤ 0 (‖robot − human‖ ≤ the 0.3 m radius)."""
        return self.min_clearance <= 0.0

    @property
    def violations(self) -> int:
        return int(np.sum(self.collided))

    @classmethod
    def joined(cls, parts: list[RobotFalsification], seconds: float) -> RobotFalsification:
        """The chunks' findings, in chunk order, as one."""
        by_start = ("indices", "min_clearance", "worst_inputs", "goal_reached", "out_of_bounds")
        fields = {name: np.concatenate([getattr(part, name) for part in parts]) for name in by_start}
        worst_by_round = np.concatenate([part.worst_by_round for part in parts], axis=1)
        return cls(**fields, worst_by_round=worst_by_round, seconds=seconds)


def falsify_robot(
    vf: ValueFunction,
    starts: int | np.ndarray,
    search: RobotSearch | None = None,
    *,
    chunk_starts: int = 8,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
) -> RobotFalsification:
    """Search each start's worst human (CEM over s, see the module docstring) for the goal-seeking
    robot under ``search.mode``'s filter. ``starts``: how many (indices 0…N−1) or the indices
    themselves; they run in chunks of ``chunk_starts`` starts (× ``search.samples`` rows each)."""
    search = search or RobotSearch()
    if vf.scenario != "human_robot":
        raise ValueError(f"the robot falsifier runs the human_robot scenario, got a model of {vf.scenario!r}")
    indices = np.arange(starts) if np.isscalar(starts) else np.asarray(starts, dtype=np.int64)
    if indices.ndim != 1 or not len(indices):
        raise ValueError(f"starts must be a positive count or a 1-D array of indices, got {starts!r}")
    if chunk_starts < 1:
        raise ValueError(f"chunk_starts must be at least 1, got {chunk_starts}")
    began = time.perf_counter()
    chunks = [indices[i : i + chunk_starts] for i in range(0, len(indices), chunk_starts)]
    with using_backend(backend, address) as runner:
        desc = f"robot falsifier ({search.mode})" if progress else None
        parts = runner.map(_search_chunk, vf, search, chunks, sizes=[len(c) for c in chunks], desc=desc, unit="start")
    return RobotFalsification.joined(parts, round(time.perf_counter() - began, 1))


def _search_chunk(vf: ValueFunction, search: RobotSearch, indices: np.ndarray) -> RobotFalsification:
    """CEM for the starts ``indices`` (M,): every round one batch of M × samples episodes."""
    m, k, segments = len(indices), search.samples, search.segments
    envs = gym.make_vec(
        ENV_ID,
        num_envs=m * k,
        vectorization_mode="vector_entry_point",
        walker="external",
        max_time=search.max_time,
        dt=search.dt,
    )
    base = envs
    if search.mode != "none":
        envs = SafetyFilterVectorWrapper(envs, vf, mode=search.mode)
    options = search.starts.draw(indices, search.seed, base.single_env)
    step_segment = np.minimum((np.arange(search.steps) * segments) // search.steps, segments - 1)
    settings = search.settings

    def first_round(rngs: list[np.random.Generator]) -> np.ndarray:  # (M, K, S)
        return np.stack([_first_round(rng, k, segments) for rng in rngs])

    cem = CrossEntropySearch(settings, settings.generators(indices), first_round, -1.0, 1.0)
    best_goal, best_out = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
    for _ in range(search.rounds):
        candidates = cem.ask()
        flat = candidates.reshape(m * k, segments)
        clearance, goal, out = _rollouts(envs, base, indices, options, flat, step_segment, search)
        clearance, goal, out = (a.reshape(m, k) for a in (clearance, goal, out))
        worst, better = cem.tell(candidates, clearance)
        rows = np.arange(m)
        best_goal[better], best_out[better] = goal[rows, worst][better], out[rows, worst][better]
    envs.close()
    return RobotFalsification(
        np.asarray(indices), cem.best_score, cem.best_candidate, best_goal, best_out, cem.best_by_round
    )


def _first_round(rng: np.random.Generator, samples: int, segments: int) -> np.ndarray:
    """(samples, segments): s ≡ +1, −1, 0, then half bang-bang (±1 per segment), half uniform."""
    fixed = np.array([np.ones(segments), -np.ones(segments), np.zeros(segments)])
    rest = samples - len(fixed)
    bang = rng.choice([-1.0, 1.0], size=(rest // 2 + rest % 2, segments))
    uniform = rng.uniform(-1.0, 1.0, size=(rest // 2, segments))
    return np.concatenate([fixed, bang, uniform])


def _rollouts(
    envs: Any,
    base: Any,
    indices: np.ndarray,
    options: dict[str, np.ndarray],
    inputs: np.ndarray,
    step_segment: np.ndarray,
    search: RobotSearch,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode per row (start i's candidates are rows i·K … i·K + K − 1) with the inputs s
    (rows, segments): the smallest clearance up to each episode's end, and whether it ended on the
    goal or out of the workspace."""
    rows, k = len(inputs), search.samples
    start_of_row = np.repeat(np.arange(len(indices)), k)
    envs.reset(seed=[int(search.seed + index) for index in indices[start_of_row]])
    for start in range(len(indices)):  # each start's rows to its options (reset options reach every row reset)
        mask = start_of_row == start
        chosen = {key: value[start] for key, value in options.items()}
        envs.reset(options={**chosen, "reset_mask": mask})
    clearance = np.linalg.norm(base.robot[:, :2] - base.human, axis=1) - base.single_env.collision_radius
    alive = np.ones(rows, dtype=bool)
    goal, out = np.zeros(rows, dtype=bool), np.zeros(rows, dtype=bool)
    goal_position = base.single_env.robot_goal
    for step in range(search.steps):
        base.set_adversary_inputs(np.where(alive, inputs[:, step_segment[step]], 0.0))
        _, _, terminated, truncated, info = envs.step(goal_seeking_turns(base.robot, goal_position))
        clearance = np.where(alive, np.minimum(clearance, info["clearance"]), clearance)
        goal |= alive & info["goal_reached"]
        out |= alive & info["out_of_bounds"]
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return clearance, goal, out


def certify_robot_closed_loop(
    vf: ValueFunction,
    starts: int,
    search: RobotSearch | None = None,
    failure_probability: float = 1e-3,
    *,
    chunk_starts: int = 8,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
) -> tuple[dict[str, Any], RobotFalsification]:
    """The record ``robot_closed_loop_certification`` for N = ``starts`` falsified starts: k = the starts
    where the search found a collision, ε the binomial tail bound at β = ``failure_probability``
    (:func:`~filters.assurance.statistics.binomial_tail_epsilon`, as the library's other certificates)."""
    search = search or RobotSearch()
    result = falsify_robot(
        vf, starts, search, chunk_starts=chunk_starts, backend=backend, address=address, progress=progress
    )
    record = robot_certificate_record(search, result, failure_probability, chunk_starts)
    return record, result


def robot_certificate_record(
    search: RobotSearch, result: RobotFalsification, failure_probability: float = 1e-3, chunk_starts: int = 8
) -> dict[str, Any]:
    """The stored record of a falsification (see :func:`certify_robot_closed_loop`)."""
    from filters.training.export import code_version

    count, violations = len(result.indices), result.violations
    filtered = {"none": "with no filter", "nominal": "under the trajectory filter in nominal mode (b frozen at 1)"}
    policy = f"goal-seeking robot, gain {GOAL_GAIN:g}, ±{GOAL_TURN_LIMIT:g} rad/s, " + filtered.get(
        search.mode, "under the default trajectory filter (adaptive)"
    )
    return {
        "adversary": search.adversary(),
        "policy": policy,
        "mode": search.mode,
        "starts": search.starts.describe(),
        "start_distribution": asdict(search.starts),
        "horizon_s": search.max_time,
        "dt": search.dt,
        "seed": search.seed,
        "search": {
            "segments": search.segments,
            "samples": search.samples,
            "rounds": search.rounds,
            "elite_fraction": search.elite_fraction,
            "chunk_starts": chunk_starts,
        },
        "samples": count,
        "violations": violations,
        "epsilon": binomial_tail_epsilon(count, violations, failure_probability),
        "failure_probability": failure_probability,
        "confidence": 1 - failure_probability,
        "worst_clearance": float(result.min_clearance.min()),
        "seconds": result.seconds,
        "code_version": code_version(),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m filters.assurance.robot_falsify",
        description="Falsify the goal-seeking robot under the human-robot filter against the human the model "
        "admits, and certify the closed loop (robot_closed_loop_certification).",
    )
    parser.add_argument("--model", default="human_robot", help="the model (scenario name or folder)")
    parser.add_argument("--starts", type=int, default=64, help="how many starts N (indices 0..N-1)")
    parser.add_argument("--mode", choices=MODES, default="adaptive")
    parser.add_argument("--segments", type=int, default=8)
    parser.add_argument("--samples", type=int, default=12, help="candidate sequences per start and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--chunk-starts", type=int, default=16, help="starts per chunk (x samples rows each)")
    parser.add_argument("--failure-probability", type=float, default=1e-3, help="β of the bound")
    parser.add_argument("--write", action="store_true", help="store the record in the model's JSON (adaptive only)")
    add_backend_arguments(parser)
    args = parser.parse_args(argv)
    if args.write and args.mode != "adaptive":
        parser.error("--write stores the default (adaptive) filter's certificate: drop --mode or --write")
    vf = load_value_function(args.model)
    search = RobotSearch(args.mode, args.segments, args.samples, args.rounds, seed=args.seed)
    with backend_from_arguments(parser, args) as backend:
        record, result = certify_robot_closed_loop(
            vf,
            args.starts,
            search,
            args.failure_probability,
            chunk_starts=args.chunk_starts,
            backend=backend,
            progress=True,
        )
    print(
        f"{args.mode}: {record['violations']} collisions in {record['samples']} starts, ε = {record['epsilon']:.4f} "
        f"at β = {args.failure_probability:g}; worst clearance {record['worst_clearance']:+.3f} m; "
        f"goal reached in {int(result.goal_reached.sum())} worst episodes; {record['seconds']:.0f} s"
    )
    if args.write:
        from filters.model.file_format import update_metadata

        update_metadata(vf.directory, robot_closed_loop_certification=record)
        print(f"wrote robot_closed_loop_certification to {vf.directory}/model.json")


if __name__ == "__main__":
    main()
