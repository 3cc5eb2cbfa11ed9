"""The robot falsifier's certificate: the record it stores in the model's JSON, and under which key.

N falsified starts that the filter calls safe, k of them with a collision in the worst episode
found, give the binomial tail bound of :func:`filters.assurance.statistics.binomial_tail_epsilon`
(as :func:`~filters.assurance.certificates.certify_closed_loop` does): with confidence 1 − β, at
most a fraction ε of the starts from the distribution that the filter calls safe end in a
collision against this adversary. The starts it calls unsafe, and their collisions, are recorded
apart. The record names the adversary (the strategy and the search's budget), the policy, the
start set, the episode and the code version, so the model card can print it and the command
that remakes it.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from filters.assurance.robot_search import RobotFalsification, RobotSearch
from filters.assurance.robot_strategies import GOAL_GAIN, GOAL_TURN_LIMIT
from filters.assurance.statistics import binomial_tail_epsilon

__all__ = ["certificate_key", "robot_certificate_record"]


def robot_certificate_record(
    search: RobotSearch, result: RobotFalsification, failure_probability: float = 1e-3, chunk_starts: int = 8
) -> dict[str, Any]:
    """The stored record of a falsification (see the module docstring): N = the starts the filter called
    safe, k = their collisions, ε at β = ``failure_probability``; ``chunk_starts`` is recorded to
    reproduce the run."""
    from filters.training.export import code_version

    count, violations = int(np.sum(result.called_safe)), result.violations
    filtered = {"none": "with no filter", "nominal": "under the trajectory filter in nominal mode (b frozen at 1)"}
    policy = f"goal-seeking robot, gain {GOAL_GAIN:g}, ±{GOAL_TURN_LIMIT:g} rad/s, " + filtered.get(
        search.mode, "under the default trajectory filter (adaptive)"
    )
    if search.opponent_steps is not None:
        policy += f", opponent_steps={search.opponent_steps}"
    safe_clearance = result.min_clearance[result.called_safe]
    return {
        "adversary": search.adversary(),
        "policy": policy,
        "mode": search.mode,
        "strategy": search.strategy,
        "opponent_steps": search.opponent_steps,
        "start_set": search.starts.name,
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
            **({"lead_s": search.lead} if search.strategy == "pursuit" else {}),
        },
        "starts_drawn": len(result.indices),
        "starts_called_unsafe": result.called_unsafe,
        "collisions_from_unsafe_starts": result.unsafe_start_collisions,
        "samples": count,
        "violations": violations,
        "epsilon": binomial_tail_epsilon(count, violations, failure_probability),
        "failure_probability": failure_probability,
        "confidence": 1 - failure_probability,
        "worst_clearance": float(safe_clearance.min()) if len(safe_clearance) else None,
        "seconds": result.seconds,
        "code_version": code_version(),
    }


def certificate_key(search: RobotSearch) -> str:
    """The model JSON's key of a search's certificate: ``robot_closed_loop_certification`` for the
    open-loop search over the crossings, ``robot_closed_loop_certification_near`` for the pursuit over
    the near starts, ``robot_closed_loop_certification_<start set>_<strategy>`` for the others."""
    start_set, strategy = search.starts.name, search.strategy
    if (start_set, strategy) == ("crossing", "open_loop"):
        return "robot_closed_loop_certification"
    if (start_set, strategy) == ("near", "pursuit"):
        return "robot_closed_loop_certification_near"
    return f"robot_closed_loop_certification_{start_set}_{strategy}"
