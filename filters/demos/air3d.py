"""Air3D "engine failure": the adaptive filter escapes, the nominal one is caught."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from filters.demos.recording import Rollout, run_episode
from filters.guard.safety_filter import SafetyFilterWrapper
from filters.model.value_function import ValueFunction
from filters.viz.plotting import pyplot, save_figure
from safe_envs.envs.air3d import heading_controller

AIR3D_DEMO_START = {"evader": (0.25, -0.25, np.pi / 2), "relative": (0.6, -0.3, np.pi / 2)}
AIR3D_FAILURE = (0.0025, 0.25)


def run_air3d_engine_failure(vf: ValueFunction, mode: str | None, dt: float = 0.0025) -> Rollout:
    """One episode of the demo: ``mode`` is "adaptive", "nominal" or None (no filter).

    Runs the full second even after a collision, as the paper's figure does, so that the
    trajectories can be compared; ``collided`` records whether the distance ever fell to 0.25 m.
    """
    env = gym.make("ParamAir3D-v0", beta_schedule="engine_failure", dt=dt, pursuer="worst_case", value_function=vf)
    if mode is not None:
        env = SafetyFilterWrapper(env, vf, mode=mode)  # the filter's defaults: certified level, look-ahead

    def head_north(env: gym.Env, observation: np.ndarray) -> np.ndarray:
        core = env.unwrapped
        return np.array([heading_controller(core.evader[2], core.turn_bound())], dtype=np.float32)

    return run_episode(env, head_north, mode or "none", seed=0, options=AIR3D_DEMO_START)


def air3d_demo_figure(vf: ValueFunction, out: Path, dt: float = 0.0025) -> dict[str, Rollout]:
    """Both filters through the engine failure; writes the paper-style figure."""
    plt = pyplot()

    rollouts = {mode: run_air3d_engine_failure(vf, mode, dt) for mode in ("adaptive", "nominal")}
    colors = {"adaptive": "#1f77b4", "nominal": "#d62728"}
    fig = plt.figure(figsize=(15, 9))
    grid = fig.add_gridspec(2, 6)

    # Top: BRT slices in relative coordinates before, during and after the failure.
    moments = [
        ("before the failure (β = 1.0)", 0.0),
        ("during (β = −1.5)", AIR3D_FAILURE[0] + dt),
        ("after repair (β = 1.0)", AIR3D_FAILURE[1]),
    ]
    axis = np.linspace(-1, 1, 161)
    g1, g2 = np.meshgrid(axis, axis, indexing="ij")
    for k, (title, moment) in enumerate(moments):
        ax = fig.add_subplot(grid[0, 2 * k : 2 * k + 2])
        for mode, rollout in rollouts.items():
            index = int(np.argmin(np.abs(np.array(rollout.time) - moment)))
            x = rollout.series("state")[index]
            beta = rollout.series("beta")[index, 0] if mode == "adaptive" else 1.0
            states = np.stack([g1.ravel(), g2.ravel(), np.full(g1.size, x[2])], axis=1)
            values = vf.value(states, [beta]).reshape(g1.shape)
            style = "-" if mode == "adaptive" else "--"
            ax.contour(g1, g2, values, levels=[0], colors=[colors[mode]], linestyles=style, linewidths=1.5)
            ax.plot(*x[:2], "o", color=colors[mode], label=f"{mode}: x_r, BRT at β = {beta:+.1f}")
        ax.add_patch(plt.Circle((0, 0), 0.25, color="k", fill=False, ls=":"))
        ax.set_title(f"t = {moment:.4f} s, {title}")
        ax.set_aspect("equal")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_xlabel("x1 [m]")
        ax.set_ylabel("x2 [m]")
        ax.legend(loc="lower left", fontsize=7)

    # Bottom: absolute trajectories and the distance between the vehicles.
    for k, (mode, rollout) in enumerate(rollouts.items()):
        ax = fig.add_subplot(grid[1, 3 * k : 3 * k + 2])
        evader, pursuer = rollout.series("evader"), rollout.series("pursuer")
        ax.axhspan(0.6, 1.6, color="#c7e9c0", label="goal band (north)")
        ax.plot(evader[:, 0], evader[:, 1], color=colors[mode], label="evader")
        ax.plot(pursuer[:, 0], pursuer[:, 1], color="k", label="pursuer (worst case)")
        closest = int(np.argmin(rollout.distance))
        ax.add_patch(plt.Circle(evader[closest, :2], 0.25, color=colors[mode], fill=False, ls=":"))
        ax.plot(*pursuer[closest, :2], "kx")
        verdict = "collision" if rollout.collided else "no collision"
        ax.set_title(f"{mode} filter: {verdict}, min distance {rollout.min_distance:.3f} m")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(loc="lower right", fontsize=7)
        ax = fig.add_subplot(grid[1, 3 * k + 2])
        ax.plot(rollout.time, rollout.distance, color=colors[mode])
        ax.axhline(0.25, color="k", ls=":", label="collision radius")
        ax.axvspan(*AIR3D_FAILURE, color="#fdd0a2", label="engine failure")
        ax.set_xlabel("t [s]")
        ax.set_ylabel("distance [m]")
        ax.legend(fontsize=7)
    save_figure(fig, out, "Air3D engine failure: adaptive (parameter-conditioned) vs nominal safety filter")
    return rollouts


def run_demo(vf: ValueFunction, out: Path, **options) -> dict[str, Rollout]:
    """The demo's figure and its printed verdicts."""
    rollouts = air3d_demo_figure(vf, out)
    for mode, rollout in rollouts.items():
        verdict = "COLLISION" if rollout.collided else "no collision"
        print(
            f"{mode:>8} filter: {verdict:>12}, minimum distance {rollout.min_distance:.4f} m, "
            f"filter active on {np.mean(rollout.filter_active):.0%} of steps"
        )
    return rollouts
