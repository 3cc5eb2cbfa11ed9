"""Falsify the human–robot closed loop: the robot under its filter against the human the model admits.

The falsifier of :mod:`filters.assurance.falsify` simulates the *tube's own system* (the human, its
velocity the agent's action), so it cannot test the loop the human–robot filter serves: a robot
steered by a policy, kept out of the human's FRT by the trajectory check. This module tests that
loop on the env itself:

- **the human** is the env's ``"external"`` walker: each step it heads at goal_heading + w(b)·s,
  where w(b) is the half-width of the FRT's arc of headings at the env's current belief and
  s ∈ [−1, 1] the adversary's input, so it ranges over exactly the headings the model admits; its
  off-goal headings lower the belief, as the env's update gives it;
- **the robot** is the goal-seeking policy
  (:func:`~filters.assurance.robot_strategies.goal_seeking_turns`: it turns towards its goal
  with gain 3, saturated at ±2 rad/s, and knows nothing of the human) under the default filter
  (the trajectory check) in ``"adaptive"`` or ``"nominal"`` mode, or unfiltered (``"none"``: the
  check that the search finds collisions);
- **the search** is CEM per start (:class:`~filters.assurance.search.CrossEntropySearch`, the
  falsifier's own) over piecewise-constant sequences (``segments`` equal pieces of the episode)
  of one value in [−1, 1] per piece: round one holds the constants +1, −1 and 0, bang-bang
  sequences and uniform ones; each later round samples a diagonal Gaussian refitted to the elite
  fraction of the lowest scores so far (at least 2 elites, standard deviations floored at 0.1),
  clipped to [−1, 1]. The score is the episode's smallest clearance ‖robot − human‖ − 0.3 m (a
  collision: ≤ 0), up to its end (collision, goal, leaving the workspace or the time limit);
- **the strategy** (:mod:`filters.assurance.robot_strategies`) turns a sequence into each step's
  s: ``"open_loop"`` plays it as s itself; ``"pursuit"`` plays s = clip(offset / w(b) + θ, −1, 1),
  the offset of the heading towards the robot's position 0.5 s ahead from the goal direction and
  θ the sequence's value: a closed-loop chase inside the arc (θ = 0) whose steps at the arc's edge,
  while the robot lies outside the arc, lower the belief and widen the arc;
- **the starts** (:mod:`filters.assurance.robot_starts`) are reset options of the env drawn in
  the driver: ``"crossing"`` (:class:`StartDistribution`, the env's default crossing) or
  ``"near"`` (:class:`NearStarts`: the robot 0.6–1.5 m from the human, at any bearing and
  heading).

A start counts as a violation only if the filter calls it safe: its first decision has a safe
option (``info["no_safe_action"]`` False at the first step; every start of the unfiltered robot).
The starts it calls unsafe, and their collisions, are reported apart
(:attr:`~filters.assurance.robot_search.RobotFalsification.called_safe`). The search's settings
and findings are :mod:`filters.assurance.robot_search`'s.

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
fraction ε of the starts from the distribution that the filter calls safe end in a collision
against this adversary (:mod:`filters.assurance.robot_certificate`). It is stored in the model's
JSON under :func:`~filters.assurance.robot_certificate.certificate_key`:
``robot_closed_loop_certification`` for the open-loop search over the crossings
(``python -m filters.assurance.robot_falsify --starts N --write``),
``robot_closed_loop_certification_near`` for the pursuit over the near starts (``--strategy
pursuit --start-set near``).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import gymnasium as gym
import numpy as np

from filters.assurance.backend import Backend, add_backend_arguments, backend_from_arguments, using_backend
from filters.assurance.engine import filtered_stepper
from filters.assurance.robot_certificate import certificate_key, robot_certificate_record
from filters.assurance.robot_search import MODES, RobotFalsification, RobotSearch
from filters.assurance.robot_starts import START_SETS, NearStarts, StartDistribution
from filters.assurance.robot_strategies import DEFAULT_LEAD, STRATEGIES, goal_seeking_turns, pursuit_inputs
from filters.assurance.search import CrossEntropySearch
from filters.guard.safety_filter import SafetyFilter
from filters.model.value_function import ValueFunction, load_value_function
from safe_envs.deprecation import renamed_keywords

__all__ = [
    "MODES",
    "START_SETS",
    "STRATEGIES",
    "NearStarts",
    "RobotFalsification",
    "RobotSearch",
    "StartDistribution",
    "certificate_key",
    "certify_robot_closed_loop",
    "falsify_robot",
    "goal_seeking_turns",
    "robot_certificate_record",
]

ENV_ID = "ParamHumanRobot-v0"


@renamed_keywords(vf="value_function")
def falsify_robot(
    value_function: ValueFunction,
    starts: int | np.ndarray,
    search: RobotSearch | None = None,
    *,
    chunk_starts: int = 8,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
) -> RobotFalsification:
    """Search each start's worst human (CEM over ``search.strategy``'s sequences, see the module
    docstring) for the goal-seeking robot under ``search.mode``'s filter, from ``search.starts``.
    ``starts``: how many (indices 0…N−1) or the indices themselves; they run in chunks of
    ``chunk_starts`` starts (× ``search.samples`` rows each)."""
    search = search or RobotSearch()
    if value_function.scenario != "human_robot":
        raise ValueError(
            f"the robot falsifier runs the human_robot scenario, got a model of {value_function.scenario!r}"
        )
    indices = np.arange(starts) if np.isscalar(starts) else np.asarray(starts, dtype=np.int64)
    if indices.ndim != 1 or not len(indices):
        raise ValueError(f"starts must be a positive count or a 1-D array of indices, got {starts!r}")
    if chunk_starts < 1:
        raise ValueError(f"chunk_starts must be at least 1, got {chunk_starts}")
    began = time.perf_counter()
    chunks = [indices[i : i + chunk_starts] for i in range(0, len(indices), chunk_starts)]
    with using_backend(backend, address) as runner:
        desc = f"robot falsifier ({search.mode}, {search.strategy}, {search.starts.name})" if progress else None
        parts = runner.map(
            _search_chunk, value_function, search, chunks, sizes=[len(c) for c in chunks], desc=desc, unit="start"
        )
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
    envs = filtered_stepper(base, None if search.mode == "none" else SafetyFilter(vf, **search.filter_options))
    options = search.starts.draw(indices, search.seed, base.single_env)
    step_segment = np.minimum((np.arange(search.steps) * segments) // search.steps, segments - 1)
    settings = search.settings

    def first_round(rngs: list[np.random.Generator]) -> np.ndarray:  # (M, K, S)
        return np.stack([_first_round(rng, k, segments) for rng in rngs])

    cem = CrossEntropySearch(settings, settings.generators(indices), first_round, -1.0, 1.0)
    best_goal, best_out = np.zeros(m, dtype=bool), np.zeros(m, dtype=bool)
    called_safe = np.zeros(m, dtype=bool)
    for _ in range(search.rounds):
        candidates = cem.ask()
        flat = candidates.reshape(m * k, segments)
        clearance, goal, out, safe = _rollouts(envs, base, indices, options, flat, step_segment, search)
        clearance, goal, out, safe = (a.reshape(m, k) for a in (clearance, goal, out, safe))
        worst, better = cem.tell(candidates, clearance)
        rows = np.arange(m)
        best_goal[better], best_out[better] = goal[rows, worst][better], out[rows, worst][better]
        called_safe |= safe.any(axis=1)  # the first decision is the start's alone; any row with a safe option
    envs.close()
    return RobotFalsification(
        np.asarray(indices),
        cem.best_score,
        cem.best_candidate,
        best_goal,
        best_out,
        cem.best_by_round,
        called_safe=called_safe,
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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """One episode per row (start i's candidates are rows i·K … i·K + K − 1) with the candidates
    (rows, segments) played by ``search.strategy``: the smallest clearance up to each episode's end,
    whether it ended on the goal or out of the workspace, and whether the filter's first decision
    had a safe option (always, unfiltered)."""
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
    pursuit = search.strategy == "pursuit"
    called_safe = np.ones(rows, dtype=bool)
    for step in range(search.steps):
        values = inputs[:, step_segment[step]]
        if pursuit:
            values = pursuit_inputs(base, values, search.lead)
        base.set_adversary_inputs(np.where(alive, values, 0.0))
        _, _, terminated, truncated, info = envs.step(goal_seeking_turns(base.robot, goal_position))
        if step == 0 and "no_safe_action" in info:
            called_safe = ~np.asarray(info["no_safe_action"], dtype=bool)
        clearance = np.where(alive, np.minimum(clearance, info["clearance"]), clearance)
        goal |= alive & info["goal_reached"]
        out |= alive & info["out_of_bounds"]
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    return clearance, goal, out, called_safe


@renamed_keywords(vf="value_function")
def certify_robot_closed_loop(
    value_function: ValueFunction,
    starts: int,
    search: RobotSearch | None = None,
    failure_probability: float = 1e-3,
    *,
    chunk_starts: int = 8,
    backend: str | Backend | None = None,
    address: str | None = None,
    progress: bool = False,
) -> tuple[dict[str, Any], RobotFalsification]:
    """The record stored under :func:`certificate_key` for ``starts`` falsified starts: N = the starts
    the filter called safe, k = those where the search found a collision, ε the binomial tail bound
    at β = ``failure_probability`` (:func:`~filters.assurance.statistics.binomial_tail_epsilon`, as
    the library's other certificates); the starts called unsafe, and their collisions, apart."""
    search = search or RobotSearch()
    result = falsify_robot(
        value_function, starts, search, chunk_starts=chunk_starts, backend=backend, address=address, progress=progress
    )
    record = robot_certificate_record(search, result, failure_probability, chunk_starts)
    return record, result


def _parser() -> argparse.ArgumentParser:
    """The command line's options."""
    parser = argparse.ArgumentParser(
        prog="python -m filters.assurance.robot_falsify",
        description="Falsify the goal-seeking robot under the human-robot filter against the human the model "
        "admits, and certify the closed loop (stored under robot_closed_loop_certification, or "
        "robot_closed_loop_certification_near for --strategy pursuit --start-set near).",
    )
    parser.add_argument("--model", default="human_robot", help="the model (scenario name or folder)")
    parser.add_argument("--starts", type=int, default=64, help="how many starts N (indices 0..N-1)")
    parser.add_argument(
        "--start-set",
        choices=tuple(START_SETS),
        default="crossing",
        help="where the starts lie: the env's default crossing, or near (the robot 0.6-1.5 m from the human, "
        "any bearing and heading)",
    )
    parser.add_argument(
        "--strategy",
        choices=STRATEGIES,
        default="open_loop",
        help="the human: open_loop (piecewise-constant s) or pursuit (closed-loop chase in the arc, biased by θ)",
    )
    parser.add_argument("--lead", type=float, default=DEFAULT_LEAD, help="the pursuit's lead (s)")
    parser.add_argument("--mode", choices=MODES, default="adaptive")
    parser.add_argument(
        "--opponent-steps", type=int, default=None, help="the filter's opponent_steps (default: the filter's own)"
    )
    parser.add_argument("--segments", type=int, default=8)
    parser.add_argument("--samples", type=int, default=12, help="candidate sequences per start and round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="the key of the starts' and the search's draws")
    parser.add_argument("--chunk-starts", type=int, default=16, help="starts per chunk (x samples rows each)")
    parser.add_argument("--failure-probability", type=float, default=1e-3, help="β of the bound")
    parser.add_argument(
        "--write", action="store_true", help="store the record in the model's JSON (the default adaptive filter only)"
    )
    add_backend_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> None:
    """Run the search from the command line, print its figures, and with ``--write`` store them."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.write and (args.mode != "adaptive" or args.opponent_steps is not None):
        parser.error(
            "--write stores the default (adaptive) filter's certificate: drop --mode/--opponent-steps or --write"
        )
    try:
        search = RobotSearch(
            args.mode,
            args.segments,
            args.samples,
            args.rounds,
            seed=args.seed,
            starts=START_SETS[args.start_set](),
            strategy=args.strategy,
            lead=args.lead,
            opponent_steps=args.opponent_steps,
        )
    except ValueError as error:
        parser.error(str(error))
    vf = load_value_function(args.model)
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
    worst = "none" if record["worst_clearance"] is None else f"{record['worst_clearance']:+.3f} m"
    print(
        f"{args.mode}, {args.strategy}, {args.start_set} starts: {record['violations']} collisions in "
        f"{record['samples']} starts called safe, ε = {record['epsilon']:.4f} at β = {args.failure_probability:g}; "
        f"worst clearance {worst}; {record['starts_called_unsafe']} starts called unsafe "
        f"({record['collisions_from_unsafe_starts']} of them collide); "
        f"goal reached in {int(result.goal_reached.sum())} worst episodes; {record['seconds']:.0f} s"
    )
    if args.write:
        from filters.model.file_format import update_metadata

        key = certificate_key(search)
        update_metadata(vf.directory, **{key: record})
        print(f"wrote {key} to {vf.directory}/model.json")


if __name__ == "__main__":
    main()
