"""Three vehicles: BRT slices over the pursuer's position for several collision radii."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from filters.model.value_function import ValueFunction
from filters.viz.plotting import pyplot, save_figure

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


def run_demo(vf: ValueFunction, out: Path, **options) -> dict[tuple[float, ...], float]:
    """The BRT slices and the share of pursuer positions each covers."""
    areas = three_vehicle_demo_figure(vf, out)
    for beta, area in areas.items():
        print(f"beta = {beta}: the BRT covers {area:.1%} of the pursuer positions")
    return areas
