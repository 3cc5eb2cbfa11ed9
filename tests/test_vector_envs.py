"""Gymnasium's async vector envs (fork on Linux) after the parent has used torch's thread pool.

The forked workers query the value function every step (the worst-case pursuer, the filter).
Through torch they deadlock once the parent's pool has started; the numpy path every CPU query
takes never touches torch, and its chunk threads are not inherited by a forked child. The check
runs in a subprocess under a timeout, so that it fails rather than hangs.
"""

import subprocess
import sys

import numpy as np
import pytest

from filters import load_value_function
from filters.model.numpy_network import GRADIENT_CHUNK

SCRIPT = """
import numpy as np, gymnasium as gym, safe_envs
from filters import SafetyFilterWrapper, load_value_function
import torch
vf = load_value_function({scenario!r})
torch.mm(torch.ones(512, 512), torch.ones(512, 512))  # torch's pool is running now
vf.value(np.zeros((40_000, vf.system.state_dim)), vf.system.nominal_params)  # and the chunk threads
envs = gym.make_vec(
    {env_id!r}, num_envs=2, vectorization_mode="async", value_function=vf,
    wrappers=[lambda env: SafetyFilterWrapper(env, vf)],
)
envs.reset(seed=0)
for _ in range(25):
    envs.step(np.zeros((2,) + envs.single_action_space.shape, np.float32))
envs.close()
print("done")
"""


@pytest.mark.parametrize(
    ("scenario", "env_id"), [("air3d", "ParamAir3D-v0"), ("three_vehicle", "ParamThreeVehicle-v0")]
)
def test_async_vector_envs_with_the_filter_do_not_hang_after_torch_has_run(scenario, env_id):
    code = SCRIPT.format(scenario=scenario, env_id=env_id)
    try:
        done = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=240, env={"SDL_VIDEODRIVER": "dummy"}
        )
    except subprocess.TimeoutExpired:
        pytest.fail("the async vector env hung (the forked workers deadlocked)")
    assert done.returncode == 0 and "done" in done.stdout, done.stderr


@pytest.mark.parametrize("scenario", ["air3d", "human_robot", "rocket_landing", "three_vehicle"])
@pytest.mark.parametrize("count", [32, 3 * GRADIENT_CHUNK + 17], ids=["small batch", "chunks over threads"])
def test_the_numpy_path_agrees_with_the_torch_path(scenario, count, monkeypatch):
    """Values, gradients and optimal inputs of the numpy path (in the calling thread, and in
    chunks over threads with a ragged last chunk) match torch's to 1e-5."""
    vf = load_value_function(scenario)
    system = vf.system
    rng = np.random.default_rng(3)
    states = rng.uniform(system.state_low, system.state_high, (count, system.state_dim))
    params = rng.uniform(system.beta_low, system.beta_high, (count, system.beta_dim))
    fast_value, fast_gradient = vf.value_and_gradient(states, params, horizon=0.7 * vf.horizon)
    fast_only_value = vf.value(states, params, horizon=0.7 * vf.horizon)
    fast_control = vf.optimal_control(states, params)
    monkeypatch.setattr(vf, "numpy_network", None)  # everything through torch
    value, gradient = vf.value_and_gradient(states, params, horizon=0.7 * vf.horizon)
    np.testing.assert_allclose(fast_value, value, atol=1e-5)
    np.testing.assert_allclose(fast_only_value, vf.value(states, params, horizon=0.7 * vf.horizon), atol=1e-5)
    np.testing.assert_allclose(fast_gradient, gradient, atol=1e-5 * (1 + np.abs(gradient).max()))
    control = vf.optimal_control(states, params)
    agree = np.all(np.isclose(fast_control, control, atol=1e-4 * (1 + np.abs(control).max())), axis=1)
    assert agree.mean() >= 0.97, "bang-bang inputs may differ only where a switching function is ~0"
