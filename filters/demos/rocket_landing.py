"""Rocket "drifting pad": the reach controller at the current pad position lands, the nominal one misses."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from filters.demos.recording import COLORS, Rollout, run_episode
from filters.model.value_function import ValueFunction
from filters.viz.plotting import pyplot, save_figure

# ----- rocket: the pad drifts during the descent ----------------------------------------------
# The reference implementation starts at (30, 60, 0, 0, −10, 0); from there u* reaches the target at t = 0.61 s,
# before the pad has slid its full 20 m, and the nominal rocket, which heads for y = 0, enters
# the moved pad 0.4 m inside its edge (the pad moves by exactly its half-width). From 140 m the
# descent lasts the whole second: the nominal rocket misses, the adaptive one lands.
ROCKET_DEMO_START = (30.0, 140.0, 0.0, 0.0, -10.0, 0.0)
ROCKET_REFERENCE_START = (30.0, 60.0, 0.0, 0.0, -10.0, 0.0)


def run_rocket_drift(vf: ValueFunction, mode: str, start: tuple[float, ...] = ROCKET_DEMO_START) -> Rollout:
    """The reach controller u* from ∇V at the current pad position ("adaptive") or the nominal one.

    The time-to-go is what is left until the 1 s landing deadline, so V ≤ 0 at the start means
    the pad can be reached by then (the paper's controller; the filter variant is evaluated by
    ``filters.assurance.evaluate``).
    """
    env = gym.make("ParamRocketLanding-v0", beta_schedule="drift", dt=0.01)

    query = vf.with_options(clamp_beta=True, outside_states="extrapolate")

    def reach_controller(env: gym.Env, observation: np.ndarray) -> np.ndarray:
        core = env.unwrapped
        beta = core.beta if mode == "adaptive" else core.nominal_filter_beta()
        control = query.optimal_control(core.state[None], beta, horizon=core.safety_horizon)[0]
        return control.astype(np.float32)

    return run_episode(env, reach_controller, mode, seed=0, options={"state": start})


def rocket_demo_figure(vf: ValueFunction, out: Path) -> dict[str, Rollout]:
    """Adaptive and nominal reach controllers under the drifting pad; writes the figure."""
    plt = pyplot()

    rollouts = {mode: run_rocket_drift(vf, mode) for mode in ("adaptive", "nominal")}
    system = vf.system
    fig, axes = plt.subplots(1, 3, figsize=(16, 5))
    ax = axes[0]
    times, pads = rollouts["adaptive"].time, rollouts["adaptive"].series("beta")[:, 0]
    for index, shade in zip(
        (0, int(np.argmin(np.abs(times - 0.5))), -1), ("#c7e9c0", "#74c476", "#238b45"), strict=True
    ):
        t, pad = times[index], pads[index]
        ax.add_patch(
            plt.Rectangle(
                (pad - system.pad_half_width, 0),
                2 * system.pad_half_width,
                system.pad_height,
                color=shade,
                alpha=0.6,
                label=f"pad region at t = {t:.2f} s",
            )
        )
    for mode, rollout in rollouts.items():
        states = rollout.series("state")
        verdict = "lands" if rollout.flag("landed") else "misses"
        ax.plot(states[:, 0], states[:, 1], color=COLORS[mode], label=f"{mode}: {verdict}")
        ax.plot(states[-1, 0], states[-1, 1], "o", color=COLORS[mode])
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")
    ax.set_xlim(-50, 60)
    ax.set_ylim(0, 150)
    ax.legend(fontsize=7)
    ax.set_title("trajectories")
    ax = axes[1]
    for mode, rollout in rollouts.items():
        ax.plot(rollout.time, rollout.series("state")[:, 0], color=COLORS[mode], label=f"y, {mode}")
    ax.plot(rollouts["adaptive"].time, rollouts["adaptive"].series("beta")[:, 0], "k--", label="pad centre β(t)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.legend(fontsize=7)
    ax.set_title("horizontal position and the pad")
    ax = axes[2]
    y_axis, z_axis = np.linspace(-150, 150, 151), np.linspace(10, 150, 71)
    gy, gz = np.meshgrid(y_axis, z_axis, indexing="ij")
    start = np.asarray(ROCKET_DEMO_START)
    states = np.tile(start, (gy.size, 1))
    states[:, 0], states[:, 1] = gy.ravel(), gz.ravel()
    for beta, style in ((0.0, "--"), (-20.0, "-")):
        values = vf.value(states, [beta]).reshape(gy.shape)
        ax.contour(gy, gz, values, levels=[0], colors=["k"], linestyles=style)
        ax.plot([], [], "k", ls=style, label=f"V = 0 at β = {beta:g} m")
    ax.plot(*start[:2], "k*", label="start")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("reach set slice (θ = 0, ẏ = 0, ż = −10, θ̇ = 0, τ = 1 s)")
    ax.legend(fontsize=7)
    save_figure(
        fig,
        out,
        "Rocket landing on a drifting pad: reach controller u* at the current β (adaptive) and at β = 0 (nominal)",
    )
    return rollouts


def run_demo(vf: ValueFunction, out: Path, **options) -> dict[str, Rollout]:
    """The demo's figure, and both controllers from the reference start and the demo start."""
    for mode in ("adaptive", "nominal"):
        rollout = run_rocket_drift(vf, mode, ROCKET_REFERENCE_START)
        final = rollout.infos[-1]
        print(
            f"from the reference start (30, 60): {mode:>8} {'lands' if rollout.flag('landed') else 'misses'} "
            f"at t = {final['time']:.2f} s, {abs(final['state'][0] - final['beta'][0]):.1f} m from the pad centre"
        )
    rollouts = rocket_demo_figure(vf, out)
    for mode, rollout in rollouts.items():
        verdict = "LANDS" if rollout.flag("landed") else "misses"
        final = rollout.infos[-1]
        print(
            f"{mode:>8} controller: {verdict:>6} at t = {final['time']:.2f} s, final distance to the pad "
            f"{final['distance']:.1f} m (pad centre {final['beta'][0]:+.1f} m, y = {final['state'][0]:+.1f} m)"
        )
    return rollouts
