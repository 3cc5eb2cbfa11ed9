"""Three vehicles: BRT slices over the pursuer's position for several collision radii, and the
radii jump: all three radii grow from 0.3125 m to 0.5 m at 0.5 s, the adaptive filter sees it and
the nominal one (β frozen at 0) does not. Where the jump itself puts the cars inside the new tube
no filter can save the episode; the figure tells those apart from the recoverable ones by the
evaluation's rule (:meth:`filters.guard.convention.SafetyConvention.rows_entering_tube`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from filters.guard.convention import CONVENTION_QUERY
from filters.guard.vector_wrapper import SafetyFilterVectorWrapper
from filters.model.value_function import ValueFunction
from filters.viz.plotting import pyplot, save_figure
from safe_envs.envs.three_vehicle import RADII_JUMP_TIME
from safe_envs.scenarios import get_scenario
from safe_envs.vector.task_policies import batched_task_policy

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
    plt = pyplot()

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
    save_figure(
        fig,
        out,
        "Three vehicles: BRT over the pursuer's position (heading south), evaders fixed heading north; "
        "dotted: evader–pursuer collision radii",
    )
    return areas


# ----- three vehicles: the radii jump -----------------------------------------------------------
@dataclass
class RadiiJumpRuns:
    """One filter mode's episodes under ``beta_schedule="radii_jump"``: the smallest clearance to
    the true radii per step (episodes, steps; NaN after an episode ended), the step of each
    episode's collision (the number of steps where it did not collide), its arrivals, and whether
    it is *recoverable*: a safe start that the jump did not put inside the new tube."""

    times: np.ndarray
    clearance: np.ndarray
    collision_steps: np.ndarray
    arrived: np.ndarray
    recoverable: np.ndarray

    @property
    def collided(self) -> np.ndarray:
        return self.collision_steps < len(self.times)

    def collided_by_step(self, episodes: np.ndarray | None = None) -> np.ndarray:
        """The share of the episodes (all, or those of the mask ``episodes``) collided by each step, (steps,)."""
        steps = self.collision_steps if episodes is None else self.collision_steps[episodes]
        return np.mean(steps[:, None] <= np.arange(len(self.times))[None], axis=0)


def radii_jump_runs(vf: ValueFunction, mode: str, episodes: int = 40, seed: int = 0) -> RadiiJumpRuns:
    """``episodes`` seeded 4 s episodes of the task policy (each evader turns to its goal) against
    the worst-case pursuer, under the ``mode`` filter, all in one vector env."""
    spec = get_scenario("three_vehicle")
    base = spec.make_vector_env(episodes, vf, beta_schedule="radii_jump")
    envs = SafetyFilterVectorWrapper(base, vf, mode=mode)
    policy = batched_task_policy(spec.task_policy)
    observations, _ = envs.reset(seed=[seed + i for i in range(episodes)])
    # recoverable, as the evaluation counts it: a safe start that no β change put inside the new tube
    convention = envs.convention  # the filter's, settled for this env
    query = vf.with_options(**CONVENTION_QUERY)
    recoverable = convention.is_safe(convention.vector_margins(query, base, np.arange(episodes), base.beta))
    steps = base.max_steps
    clearance = np.full((episodes, steps), np.nan)
    collision_steps, arrived = np.full(episodes, steps), np.zeros(episodes, bool)
    running, rows = np.ones(episodes, bool), np.arange(episodes)
    for step in range(steps):
        live = np.flatnonzero(running)
        before = base.beta[live].copy()
        observations, _, terminated, truncated, info = envs.step(policy(base, rows, observations))
        recoverable[convention.rows_entering_tube(query, base, live, before)] = False
        clearance[running, step] = info["clearance"][running]
        collision_steps[running & info["collision"]] = step
        arrived |= running & info["goal_reached"]
        running &= ~(terminated | truncated)
        if not running.any():
            break
    envs.close()
    return RadiiJumpRuns(base.dt * np.arange(1, steps + 1), clearance, collision_steps, arrived, recoverable)


def radii_jump_figure(vf: ValueFunction, out: Path, episodes: int = 40) -> dict[str, RadiiJumpRuns]:
    """The smallest clearance over time under both filters, and the share of episodes collided."""
    plt = pyplot()
    runs = {mode: radii_jump_runs(vf, mode, episodes) for mode in ("nominal", "adaptive")}
    colors = {"nominal": "#cb181d", "adaptive": "#2171b5"}
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for mode, run in runs.items():
        for row, recoverable in zip(run.clearance, run.recoverable, strict=True):
            # the recoverable episodes, the ones a filter answers for, drawn strong
            style = {"lw": 1.4, "alpha": 0.9} if recoverable else {"lw": 0.5, "alpha": 0.25}
            left.plot(run.times, row, color=colors[mode], **style)
        saved = run.recoverable
        style = {"ls": "--"} if mode == "nominal" else {}  # visible where the two coincide
        label = f"{mode}, all: {run.collided.sum()}/{episodes}"
        right.step(run.times, run.collided_by_step(), where="post", color=colors[mode], lw=0.8, label=label, **style)
        label = f"{mode}, recoverable: {(run.collided & saved).sum()}/{saved.sum()}"
        share = run.collided_by_step(saved) if saved.any() else np.zeros(len(run.times))
        right.step(run.times, share, where="post", color=colors[mode], lw=2.5, label=label, **style)
    for ax in (left, right):
        ax.axvline(RADII_JUMP_TIME, color="0.4", ls="--", lw=1)
        ax.set_xlabel("t [s]")
    left.axhline(0, color="k", lw=0.8)
    left.set_ylabel("smallest clearance to the true radii [m]")
    left.set_ylim(-0.3, 1.0)
    right.set_ylabel("share of episodes collided")
    right.legend(loc="center right")
    save_figure(
        fig,
        out,
        f"Three vehicles, radii jump at {RADII_JUMP_TIME:g} s (0.3125 → 0.5 m), {episodes} episodes per filter, "
        "worst-case pursuer; strong: the recoverable episodes",
    )
    return runs


def run_demo(vf: ValueFunction, out: Path, seeds: int = 40, **options) -> dict[tuple[float, ...], float]:
    """The BRT slices and the share of pursuer positions each covers; then the radii jump (its
    figure beside the slices' as ``*_radii_jump.png``) and its collisions per filter."""
    areas = three_vehicle_demo_figure(vf, out)
    for beta, area in areas.items():
        print(f"beta = {beta}: the BRT covers {area:.1%} of the pursuer positions")
    jump_out = out.with_name(out.stem.replace("_slices", "") + "_radii_jump" + out.suffix)
    runs = radii_jump_figure(vf, jump_out, seeds)
    for mode, run in runs.items():
        print(
            f"radii jump, {mode} filter: {run.collided.sum()} of {seeds} episodes collide "
            f"({(run.collided & run.recoverable).sum()} of the {run.recoverable.sum()} recoverable), "
            f"{run.arrived.sum()} reach both goals ({jump_out})"
        )
    return areas
