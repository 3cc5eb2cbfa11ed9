"""The paper's demos, reproduced with the shipped models.

    python -m filters.demos {air3d,human_robot,rocket_landing,three_vehicle} [--out PNG]

- Air3D "engine failure": the evader heads north under a safety filter while its turn-rate bound
  drops from 5 to 2.5 rad/s between t0 = 0.0025 s and t1 = 0.25 s. The adaptive filter queries
  the value function at the current β and escapes; the nominal one keeps assuming β = 1 and is
  caught.
- Human–robot "detour": the human walks round an obstacle the robot does not model, the belief
  in the confident model drops, the FRT widens and the adaptive robot swerves; the robot whose
  filter keeps b = 1 comes too close. Run over 40 random walks of the human.
- Rocket "drifting pad": the reach controller u* lands on a pad that slides 20 m during the
  descent when it queries the current pad position, and misses when it keeps the nominal one.
- Three vehicles: BRT slices over the pursuer's position for several collision radii β.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401  (registers the environments)
from filters.safety_filter import SafetyFilterWrapper
from filters.value_function import ValueFunction, load_value_function
from safe_envs.envs.air3d import heading_controller

AIR3D_DEMO_START = {"evader": (0.25, -0.25, np.pi / 2), "relative": (0.6, -0.3, np.pi / 2)}
AIR3D_FAILURE = (0.0025, 0.25)
MODES = ("none", "nominal", "adaptive")
DEFAULT_FIGURES = {
    "air3d": "figures/air3d_engine_failure.png",
    "human_robot": "figures/human_robot_detour.png",
    "rocket_landing": "figures/rocket_drifting_pad.png",
    "three_vehicle": "figures/three_vehicle_slices.png",
}
COLORS = {"none": "0.6", "nominal": "#d62728", "adaptive": "#1f77b4"}


@dataclass
class Rollout:
    """What one demo episode recorded: the info dict of every step (reset included)."""

    mode: str
    infos: list[dict] = field(default_factory=list)

    def record(self, info: dict) -> None:
        self.infos.append(info)

    def series(self, key: str) -> np.ndarray:
        """One info entry over the episode, stacked."""
        return np.array([info[key] for info in self.infos])

    @property
    def time(self) -> np.ndarray:
        return self.series("time")

    @property
    def distance(self) -> np.ndarray:
        return self.series("distance")

    @property
    def min_distance(self) -> float:
        return float(np.min(self.distance))

    @property
    def filter_active(self) -> np.ndarray:
        return np.array([bool(info.get("filter_active", False)) for info in self.infos])

    def flag(self, key: str) -> bool:
        """Whether the boolean info entry ``key`` was ever set."""
        return any(bool(info.get(key, False)) for info in self.infos)

    @property
    def collided(self) -> bool:
        return self.flag("collision")


def _pyplot():
    """matplotlib.pyplot on the file-only Agg backend (the demos run headless)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save_figure(fig, out: Path, title: str) -> None:
    """Title, lay out, write (creating the folder) and close a demo figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def run_episode(env: gym.Env, policy: Callable[[gym.Env, np.ndarray], np.ndarray], mode: str, **reset) -> Rollout:
    """Run ``policy(env, observation)`` until the episode ends, recording every info."""
    rollout = Rollout(mode)
    observation, info = env.reset(**reset)
    rollout.record(info)
    while True:
        observation, _, terminated, truncated, info = env.step(policy(env, observation))
        rollout.record(info)
        if terminated or truncated:
            break
    env.close()
    return rollout


def run_air3d_engine_failure(vf: ValueFunction, mode: str | None, dt: float = 0.0025) -> Rollout:
    """One episode of the demo: ``mode`` is "adaptive", "nominal" or None (no filter).

    Runs the full second even after a collision, as the paper's figure does, so that the
    trajectories can be compared; ``collided`` records whether the distance ever fell to 0.25 m.
    """
    env = gym.make("ParamAir3D-v0", beta_schedule="engine_failure", dt=dt, pursuer="worst_case", value_function=vf)
    if mode is not None:
        env = SafetyFilterWrapper(env, vf, mode=mode, threshold=1e-3)

    def head_north(env: gym.Env, observation: np.ndarray) -> np.ndarray:
        core = env.unwrapped
        return np.array([heading_controller(core.evader[2], core.turn_bound())], dtype=np.float32)

    return run_episode(env, head_north, mode or "none", seed=0, options=AIR3D_DEMO_START)


def air3d_demo_figure(vf: ValueFunction, out: Path, dt: float = 0.0025) -> dict[str, Rollout]:
    """Both filters through the engine failure; writes the paper-style figure."""
    plt = _pyplot()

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
    _save_figure(fig, out, "Air3D engine failure: adaptive (parameter-conditioned) vs nominal safety filter")
    return rollouts


# ----- human–robot: the human detours, the confidence drops, the robot swerves ------------------
HRI_DEMO_START = {"robot": (1.62, 1.72, -2.36), "human": (-1.6, 0.0)}
HRI_ROBOT_GOAL = (-0.25, -0.15)
HRI_OBSTACLE = (0.3, -0.1)  # a little south of the human's line, so that it detours north


def run_human_robot_detour(vf: ValueFunction, mode: str | None, seed: int = 0) -> Rollout:
    """The robot drives south-west across the human's path while the human walks round the obstacle.

    ``mode`` is "adaptive" (the FRT at the current belief), "nominal" (belief frozen at b = 1)
    or None (no filter). The human's headings are random (von Mises, κ = 10): ``seed`` draws them.
    """
    from safe_envs.envs.human_robot import goal_seeking_action

    env = gym.make(
        "ParamHumanRobot-v0",
        value_function=vf,
        robot_start=HRI_DEMO_START["robot"],
        robot_goal=HRI_ROBOT_GOAL,
        human_start=HRI_DEMO_START["human"],
        obstacle_center=HRI_OBSTACLE,
    )
    if mode is not None:
        env = SafetyFilterWrapper(env, vf, mode=mode)
    return run_episode(
        env, lambda env, obs: goal_seeking_action(obs), mode or "none", seed=seed, options=HRI_DEMO_START
    )


def human_robot_demo(vf: ValueFunction, seeds: int = 40) -> dict[str, list[Rollout]]:
    """Every mode on the same ``seeds`` human walks."""
    return {
        mode: [run_human_robot_detour(vf, mode if mode != "none" else None, seed) for seed in range(seeds)]
        for mode in MODES
    }


def _longest_run_start(flags: np.ndarray) -> int:
    """Index where the longest run of True values begins (0 if there is none)."""
    best_start, best_length, start = 0, 0, None
    for index, flag in enumerate([*flags, False]):
        if flag and start is None:
            start = index
        elif not flag and start is not None:
            if index - start > best_length:
                best_start, best_length = start, index - start
            start = None
    return best_start


def human_robot_demo_figure(vf: ValueFunction, out: Path, seeds: int = 40) -> dict[str, list[Rollout]]:
    """The detour demo over ``seeds`` walks; draws the first walk in which only the nominal robot collides."""
    plt = _pyplot()

    runs = human_robot_demo(vf, seeds)

    def detour_collision(rollout: Rollout) -> bool:
        return rollout.collided and rollout.series("belief")[-1] < 0.5

    shown = next(
        (k for k in range(seeds) if detour_collision(runs["nominal"][k]) and not runs["adaptive"][k].collided), 0
    )
    rollouts = {mode: runs[mode][shown] for mode in MODES}
    adaptive = rollouts["adaptive"]
    belief = adaptive.series("belief")
    moment = _longest_run_start(belief < 0.5)  # the detour: the longest stretch of low belief

    fig = plt.figure(figsize=(15, 6.5))
    grid = fig.add_gridspec(2, 3, width_ratios=[1.25, 1.25, 1])
    axis = np.linspace(-2, 2, 161)
    g1, g2 = np.meshgrid(axis, axis, indexing="ij")
    points = np.stack([g1.ravel(), g2.ravel()], axis=1)
    lookahead = gym.make("ParamHumanRobot-v0").unwrapped.lookahead
    obstacle = adaptive.infos[0]["obstacle"]
    for k, (title, index) in enumerate([("the detour is noticed", moment), ("closest approach (nominal)", None)]):
        ax = fig.add_subplot(grid[:, k])
        if index is None:
            index = int(np.argmin(rollouts["nominal"].distance))
        ax.add_patch(plt.Circle(obstacle[:2], obstacle[2], color="0.25", label="obstacle (unknown to the robot)"))
        for mode, color in COLORS.items():
            rollout = rollouts[mode]
            robot, human = rollout.series("robot"), rollout.series("human")
            i = min(index, len(robot) - 1)
            ax.plot(robot[: i + 1, 0], robot[: i + 1, 1], color=color, label=f"robot, {mode} filter")
            ax.plot(*robot[i, :2], "o", color=color)
            if mode == "adaptive":
                ax.plot(human[: i + 1, 0], human[: i + 1, 1], color="k", lw=1, label="human")
                ax.add_patch(plt.Circle(human[i, :2], 0.3, color="k", fill=False, ls=":"))
            if mode != "none":
                info = rollout.infos[i]
                beta = info["beta_used"]
                values = vf.value(points, beta, horizon=lookahead, clamp_params=True).reshape(g1.shape)
                style = "-" if mode == "adaptive" else "--"
                ax.contour(g1, g2, values, levels=[0], colors=[color], linestyles=style)
                ax.plot([], [], color=color, ls=style, label=f"FRT at {lookahead:g} s, b = {beta[2]:.2f}")
        ax.set_title(f"t = {adaptive.time[min(index, len(adaptive.time) - 1)]:.2f} s: {title}")
        ax.set_aspect("equal")
        ax.set_xlim(-2, 2)
        ax.set_ylim(-2, 2)
        ax.legend(loc="lower left", fontsize=7)
    ax = fig.add_subplot(grid[0, 2])
    ax.plot(adaptive.time, belief, color=COLORS["adaptive"])
    ax.set_ylabel("belief b = P(confident)")
    ax.set_title("belief in the confident model (adaptive run)")
    ax = fig.add_subplot(grid[1, 2])
    for mode, color in COLORS.items():
        ax.plot(rollouts[mode].time, rollouts[mode].distance, color=color, label=mode)
    ax.axhline(0.3, color="k", ls=":", label="collision radius")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("robot–human distance [m]")
    ax.set_ylim(0, 2.5)
    ax.legend(fontsize=7)
    counts = ", ".join(f"{mode} {sum(r.collided for r in runs[mode])}/{seeds}" for mode in MODES)
    _save_figure(fig, out, f"Human–robot detour (walk {shown}); collisions over {seeds} walks: {counts}")
    return runs


# ----- rocket: the pad drifts during the descent ----------------------------------------------
# SCENARIOS.md starts at (30, 60, 0, 0, −10, 0); from there u* reaches the target at t = 0.61 s,
# before the pad has slid its full 20 m, and the nominal rocket, which heads for y = 0, enters
# the moved pad 0.4 m inside its edge (the pad moves by exactly its half-width). From 140 m the
# descent lasts the whole second: the nominal rocket misses, the adaptive one lands.
ROCKET_DEMO_START = (30.0, 140.0, 0.0, 0.0, -10.0, 0.0)
ROCKET_REFERENCE_START = (30.0, 60.0, 0.0, 0.0, -10.0, 0.0)


def run_rocket_drift(vf: ValueFunction, mode: str, start: tuple[float, ...] = ROCKET_DEMO_START) -> Rollout:
    """The reach controller u* from ∇V at the current pad position ("adaptive") or the nominal one.

    The time-to-go is what is left until the 1 s landing deadline, so V ≤ 0 at the start means
    the pad can be reached by then (the paper's controller; the filter variant is evaluated by
    ``filters.evaluate``).
    """
    env = gym.make("ParamRocketLanding-v0", beta_schedule="drift", dt=0.01)

    def reach_controller(env: gym.Env, observation: np.ndarray) -> np.ndarray:
        core = env.unwrapped
        beta = core.beta if mode == "adaptive" else core.nominal_params()
        control = vf.optimal_control(core.state[None], beta, horizon=core.safety_horizon, clamp_params=True)[0]
        return control.astype(np.float32)

    return run_episode(env, reach_controller, mode, seed=0, options={"state": start})


def rocket_demo_figure(vf: ValueFunction, out: Path) -> dict[str, Rollout]:
    """Adaptive and nominal reach controllers under the drifting pad; writes the figure."""
    plt = _pyplot()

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
    _save_figure(
        fig,
        out,
        "Rocket landing on a drifting pad: reach controller u* at the current β (adaptive) and at β = 0 (nominal)",
    )
    return rollouts


# ----- three vehicles: BRT slices over the pursuer's position ----------------------------------
THREE_VEHICLE_EVADERS = ((-0.4, 0.0, np.pi / 2), (0.4, 0.0, np.pi / 2))
THREE_VEHICLE_PURSUER_HEADING = -np.pi / 2
THREE_VEHICLE_BETAS = ((-1.0, -1.0, -1.0), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.0, 1.0, -1.0))


def three_vehicle_slices(vf: ValueFunction, resolution: int = 161) -> tuple[np.ndarray, list[np.ndarray]]:
    """V(τ = T) over the pursuer's position for each of ``THREE_VEHICLE_BETAS`` (fixed evaders)."""
    axis = np.linspace(-1, 1, resolution)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    states = np.tile(np.array([*THREE_VEHICLE_EVADERS[0], *THREE_VEHICLE_EVADERS[1], 0.0, 0.0, 0.0]), (gx.size, 1))
    states[:, 6], states[:, 7], states[:, 8] = gx.ravel(), gy.ravel(), THREE_VEHICLE_PURSUER_HEADING
    return axis, [vf.value(states, beta).reshape(gx.shape) for beta in THREE_VEHICLE_BETAS]


def three_vehicle_demo_figure(vf: ValueFunction, out: Path) -> dict[tuple[float, ...], float]:
    """The paper's figure: the BRT over the pursuer's position for four β; returns its area fractions."""
    plt = _pyplot()

    axis, slices = three_vehicle_slices(vf)
    gx, gy = np.meshgrid(axis, axis, indexing="ij")
    fig, axes = plt.subplots(1, len(slices), figsize=(4.2 * len(slices), 4.4))
    areas = {}
    for ax, beta, values in zip(axes, THREE_VEHICLE_BETAS, slices, strict=True):
        radii = vf.system.radius_slope * np.asarray(beta) + vf.system.radius_offset
        areas[beta] = float(np.mean(values <= 0))
        ax.contourf(gx, gy, values, levels=[values.min() - 1, 0], colors=["#fcbba1"])
        ax.contour(gx, gy, values, levels=[0], colors=["#cb181d"])
        for (x, y, heading), radius in zip(THREE_VEHICLE_EVADERS, radii[1:], strict=True):
            ax.add_patch(plt.Circle((x, y), radius, color="#2171b5", fill=False, ls=":"))
            ax.arrow(x, y, 0.15 * np.cos(heading), 0.15 * np.sin(heading), width=0.02, color="#2171b5")
        ax.set_title(f"β = {beta}\nR = ({radii[0]:.2f}, {radii[1]:.2f}, {radii[2]:.2f}) m; BRT {areas[beta]:.0%}")
        ax.set_aspect("equal")
        ax.set_xlabel("pursuer x [m]")
        ax.set_ylabel("pursuer y [m]")
    _save_figure(
        fig,
        out,
        "Three vehicles: BRT over the pursuer's position (heading south), evaders fixed heading north; "
        "dotted: evader–pursuer collision radii",
    )
    return areas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scenario", choices=sorted(DEFAULT_FIGURES))
    parser.add_argument("--model", default=None, help="model folder (default: the shipped model)")
    parser.add_argument("--out", default=None)
    parser.add_argument("--seeds", type=int, default=40, help="human walks of the human_robot demo")
    args = parser.parse_args()
    vf = load_value_function(args.model or args.scenario, expected_scenario=args.scenario)
    out = Path(args.out or DEFAULT_FIGURES[args.scenario])
    if args.scenario == "air3d":
        for mode, rollout in air3d_demo_figure(vf, out).items():
            verdict = "COLLISION" if rollout.collided else "no collision"
            print(
                f"{mode:>8} filter: {verdict:>12}, minimum distance {rollout.min_distance:.4f} m, "
                f"filter active on {np.mean(rollout.filter_active):.0%} of steps"
            )
    elif args.scenario == "human_robot":
        for mode, rollouts in human_robot_demo_figure(vf, out, args.seeds).items():
            distances = np.array([r.min_distance for r in rollouts])
            print(
                f"{mode:>8}: collisions {sum(r.collided for r in rollouts)}/{len(rollouts)}, "
                f"minimum distance {distances.min():.3f} m (mean over walks {distances.mean():.3f} m), "
                f"robot at its goal {sum(r.flag('goal_reached') for r in rollouts)}/{len(rollouts)}"
            )
    elif args.scenario == "rocket_landing":
        for mode in ("adaptive", "nominal"):
            rollout = run_rocket_drift(vf, mode, ROCKET_REFERENCE_START)
            final = rollout.infos[-1]
            print(
                f"from the reference start (30, 60): {mode:>8} {'lands' if rollout.flag('landed') else 'misses'} "
                f"at t = {final['time']:.2f} s, {abs(final['state'][0] - final['beta'][0]):.1f} m from the pad centre"
            )
        for mode, rollout in rocket_demo_figure(vf, out).items():
            verdict = "LANDS" if rollout.flag("landed") else "misses"
            final = rollout.infos[-1]
            print(
                f"{mode:>8} controller: {verdict:>6} at t = {final['time']:.2f} s, final distance to the pad "
                f"{final['distance']:.1f} m (pad centre {final['beta'][0]:+.1f} m, y = {final['state'][0]:+.1f} m)"
            )
    else:
        for beta, area in three_vehicle_demo_figure(vf, out).items():
            print(f"beta = {beta}: the BRT covers {area:.1%} of the pursuer positions")
    print(f"figure written to {out}")


if __name__ == "__main__":
    main()
