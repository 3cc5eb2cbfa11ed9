"""Human–robot "detour": the human walks round an obstacle, the belief drops, the FRT widens.

With ``walker="sidestep"`` the human then heads straight for the robot whenever it is within 1 m,
with no time limit (``-v0``'s walker): the human who leaves the confident prediction, where the
nominal robot (belief frozen at b = 1) is caught in every walk and the adaptive one keeps clear,
but is kept from its goal (``python -m filters.demos human_robot --walker sidestep``). In this
demo's crossing, ``ParamHumanRobot-v1``'s chase (1 s at most, from 1.06 m, within the admitted
arc) is measured over many starts by ``python -m filters.assurance.defaults_table``."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np

from filters.demos.recording import COLORS, MODES, Rollout, run_episode
from filters.guard.safety_filter import SafetyFilterWrapper
from filters.model.value_function import ValueFunction
from filters.viz.plotting import pyplot, save_figure
from safe_envs.envs.human_robot_steering import goal_seeking_action
from safe_envs.scenarios import older_version_chosen

# ----- human–robot: the human detours, the confidence drops, the robot swerves ------------------
HRI_DEMO_START = {"robot": (1.62, 1.72, -2.36), "human": (-1.6, 0.0)}
HRI_ROBOT_GOAL = (-0.25, -0.15)
HRI_OBSTACLE = (0.3, -0.1)  # a little south of the human's line, so that it detours north


def run_human_robot_detour(vf: ValueFunction, mode: str | None, seed: int = 0, walker: str | None = None) -> Rollout:
    """The robot drives south-west across the human's path while the human walks round the obstacle.

    ``mode`` is "adaptive" (the FRT at the current belief), "nominal" (belief frozen at b = 1)
    or None (no filter). The human's headings are random (von Mises, κ = 10): ``seed`` draws them.
    ``walker``: how the human walks (the env's ``walker``; None: round the obstacle to its goal).
    """
    with older_version_chosen():  # -v0's walker, on purpose
        env = gym.make(
            "ParamHumanRobot-v0",
            value_function=vf,
            robot_start=HRI_DEMO_START["robot"],
            robot_goal=HRI_ROBOT_GOAL,
            human_start=HRI_DEMO_START["human"],
            obstacle_center=HRI_OBSTACLE,
            walker=walker,
        )
    if mode is not None:
        env = SafetyFilterWrapper(env, vf, mode=mode)
    return run_episode(
        env, lambda env, obs: goal_seeking_action(obs), mode or "none", seed=seed, options=HRI_DEMO_START
    )


def human_robot_demo(vf: ValueFunction, seeds: int = 40, walker: str | None = None) -> dict[str, list[Rollout]]:
    """Every mode on the same ``seeds`` human walks."""
    return {
        mode: [run_human_robot_detour(vf, mode if mode != "none" else None, seed, walker) for seed in range(seeds)]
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


def human_robot_demo_figure(
    vf: ValueFunction, out: Path, seeds: int = 40, walker: str | None = None
) -> dict[str, list[Rollout]]:
    """The detour demo over ``seeds`` walks; draws the first walk in which only the nominal robot collides."""
    plt = pyplot()

    runs = human_robot_demo(vf, seeds, walker)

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
                values = vf.with_options(clamp_beta=True).value(points, beta, horizon=lookahead).reshape(g1.shape)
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
    title = "Human–robot detour" if walker is None else f"Human–robot detour, {walker} walker"
    save_figure(fig, out, f"{title} (walk {shown}); collisions over {seeds} walks: {counts}")
    return runs


def run_demo(
    vf: ValueFunction, out: Path, seeds: int = 40, walker: str | None = None, **options
) -> dict[str, list[Rollout]]:
    """The demo's figure over ``seeds`` walks of the human (``walker``: how it walks), and its counts."""
    runs = human_robot_demo_figure(vf, out, seeds, walker)
    for mode, rollouts in runs.items():
        distances = np.array([r.min_distance for r in rollouts])
        print(
            f"{mode:>8}: collisions {sum(r.collided for r in rollouts)}/{len(rollouts)}, "
            f"minimum distance {distances.min():.3f} m (mean over walks {distances.mean():.3f} m), "
            f"robot at its goal {sum(r.flag('goal_reached') for r in rollouts)}/{len(rollouts)}"
        )
    return runs
