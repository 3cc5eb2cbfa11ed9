"""Run from an empty folder with the wheel's venv: the shipped models load by name and each env steps under the filter.

Read by ``python -`` (so neither the checkout nor this folder is on ``sys.path``); part of ``.ci/installed_wheel``.
"""

import sys
from pathlib import Path

import filters
from filters import SafetyFilterWrapper, load_value_function
from safe_envs.scenarios import get_scenario

SCENARIOS = ("air3d", "human_robot", "rocket_landing", "three_vehicle")
STEPS = 5

package = Path(filters.__file__).resolve().parent
assert package.is_relative_to(Path(sys.prefix).resolve()), f"filters imported from {package}, not the installed wheel"
for name in SCENARIOS:
    vf = load_value_function(name)
    assert vf.directory.resolve().is_relative_to(package), f"{name}: model read from {vf.directory}"
    env = SafetyFilterWrapper(get_scenario(name).make_env(vf), vf)
    env.reset(seed=0)
    env.action_space.seed(0)
    active = 0
    for _ in range(STEPS):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        active += bool(info["filter_active"])
        if terminated or truncated:
            break
    env.close()
    model = vf.directory.resolve().relative_to(package.parent)
    print(f"{name}: model {model}, {STEPS} steps under the filter ({active} overridden)")
