"""The filter's decisions replay from a recording: no change of the code moves them unnoticed.

``tests/data/filter_decisions.npz`` records, for each case, 1,500 steps of a seeded random policy
through ``gym.make`` plus the default ``SafetyFilterWrapper``: the action applied, whether the
filter overrode the policy, and the V it reported. The same rollouts must apply the same actions,
override at the same steps and report the same V. On the recording machine they agree bit for
bit. Elsewhere another CPU's BLAS kernels round ∇V differently in float32, which moves an action
taken from ∇V by up to about 5e-7 of the action's range: the tolerance on applied actions is 1e-6
of the range (at least 1e-5), and override flags must agree exactly. Rewrite the file with
``python tests/test_filter_decisions.py --write [CASE ...]`` only for an intended change of decisions.
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import safe_envs  # noqa: F401
from filters import SafetyFilterWrapper, load_value_function

REFERENCE = Path(__file__).resolve().parent / "data" / "filter_decisions.npz"
STEPS = 1_500
CASES = {
    "air3d": ("air3d", "ParamAir3D-v0", {}),
    "air3d_random_pursuer": ("air3d", "ParamAir3D-v0", {"pursuer": "random"}),
    "three_vehicle": ("three_vehicle", "ParamThreeVehicle-v0", {}),
    "human_robot": ("human_robot", "ParamHumanRobot-v0", {}),
    "rocket_landing": ("rocket_landing", "ParamRocketLanding-v0", {}),
}


def action_tolerance(case: str) -> float:
    """1e-6 of the env's action range, at least 1e-5: float32 rounding of ∇V, not a new decision."""
    space = gym.make(CASES[case][1]).action_space
    return max(1e-5, 1e-6 * float(np.max(space.high - space.low)))


def rollout(case: str) -> dict[str, np.ndarray]:
    """Applied actions, override flags and V of ``STEPS`` steps of a seeded random policy."""
    scenario, env_id, kwargs = CASES[case]
    env = SafetyFilterWrapper(gym.make(env_id, **kwargs), load_value_function(scenario))
    env.reset(seed=0)
    env.action_space.seed(0)
    applied, active, value = [], [], []
    for _ in range(STEPS):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        applied.append(info["applied_action"])
        active.append(info["filter_active"])
        value.append(info["value"])
        if terminated or truncated:
            env.reset()
    return {"applied": np.array(applied), "active": np.array(active), "value": np.array(value)}


@pytest.mark.parametrize("case", list(CASES))
def test_the_filter_decides_as_recorded(case):
    reference = np.load(REFERENCE)
    now = rollout(case)
    assert 0 < now["active"].sum(), "the rollout must exercise the override"
    np.testing.assert_array_equal(now["active"], reference[f"{case}/active"])
    np.testing.assert_allclose(now["applied"], reference[f"{case}/applied"], rtol=0, atol=action_tolerance(case))
    np.testing.assert_allclose(now["value"], reference[f"{case}/value"], rtol=0, atol=1e-5)


if __name__ == "__main__" and "--write" in sys.argv:
    # ``--write [CASE ...]``: re-record the named cases (all by default), keep the others as they are
    named = sys.argv[sys.argv.index("--write") + 1 :] or list(CASES)
    unknown = sorted(set(named) - set(CASES))
    if unknown:
        sys.exit(f"unknown case(s) {unknown}; the cases are {list(CASES)}")
    records = dict(np.load(REFERENCE)) if REFERENCE.exists() else {}
    records.update({f"{case}/{key}": array for case in named for key, array in rollout(case).items()})
    REFERENCE.parent.mkdir(exist_ok=True)
    np.savez_compressed(REFERENCE, **records)
    print(f"wrote {REFERENCE}: {', '.join(f'{k} {v.shape}' for k, v in records.items())}")
