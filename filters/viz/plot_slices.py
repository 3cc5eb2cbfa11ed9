"""BRT slices of a parameter-conditioned model for several β (the paper's "BRT slices" figure).

    python -m filters.viz.plot_slices [--model air3d] [--out figures/air3d_brt_slices.png]

Draws the network's tube {V < 0} at τ = T and heading x3 = π/2 for β = 1.5 … −1.5 and, where
the model folder has ``grid_slices.npz`` (written by benchmarks/air3d_grid_agreement.py), the
grid solver's zero level set over it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from filters.model.value_function import ValueFunction, load_value_function
from filters.viz.plotting import pyplot

BETAS = (1.5, 0.75, 0.0, -0.75, -1.5)


def air3d_slice_figure(vf: ValueFunction, out: Path, betas=BETAS, heading: float = np.pi / 2, resolution: int = 201):
    """Write the figure and return the tube's area fraction per β on the slice."""
    plt = pyplot()
    reference = None
    if vf.directory is not None and (vf.directory / "grid_slices.npz").exists():
        with np.load(vf.directory / "grid_slices.npz") as data:
            reference = {key: data[key] for key in data.files}
    axis = np.linspace(-1.0, 1.0, resolution)
    x1, x2 = np.meshgrid(axis, axis, indexing="ij")
    states = np.stack([x1.ravel(), x2.ravel(), np.full(x1.size, heading)], axis=1)
    fig, axes = plt.subplots(1, len(betas), figsize=(3.2 * len(betas), 3.9), sharey=True)
    areas = {}
    for ax, beta in zip(axes, betas, strict=True):
        values = vf.value(states, [beta]).reshape(x1.shape)
        areas[beta] = float(np.mean(values < 0))
        ax.contourf(x1, x2, values, levels=[-10, 0], colors=["#9ecae1"])
        ax.contour(x1, x2, values, levels=[0], colors=["#08519c"], linewidths=2)
        if reference is not None:
            index = np.flatnonzero(np.isclose(reference["betas"], beta))
            if index.size:
                g1, g2 = np.meshgrid(reference["x1"], reference["x2"], indexing="ij")
                ax.contour(
                    g1,
                    g2,
                    reference["values"][index[0]],
                    levels=[0],
                    colors=["#d62728"],
                    linewidths=1.5,
                    linestyles="--",
                )
        ax.add_patch(plt.Circle((0, 0), 0.25, fill=False, color="k", lw=1, ls=":"))
        ax.set_title(f"β = {beta:+.2f}  (ω̄e = {4 + beta:.2f} rad/s)")
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.set_xlabel("x1 [m]")
    axes[0].set_ylabel("x2 [m]")
    handles = [
        plt.Line2D([], [], color="#08519c", lw=2, label="network BRT boundary (filled: BRT)"),
        plt.Line2D([], [], color="k", lw=1, ls=":", label="collision set"),
    ]
    if reference is not None:
        handles.insert(1, plt.Line2D([], [], color="#d62728", lw=1.5, ls="--", label="grid solver (hj_reachability)"))
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    fig.suptitle(f"Air3D BRT slices at relative heading x3 = π/2, τ = {vf.horizon:g} s: one network, queried at five β")
    fig.tight_layout(rect=(0, 0.1, 1, 0.95))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return areas


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="air3d")
    parser.add_argument("--out", default="figures/air3d_brt_slices.png")
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="air3d")
    areas = air3d_slice_figure(vf, Path(args.out))
    print("BRT area on the slice x3 = pi/2, [-1, 1]^2:")
    for beta, area in areas.items():
        print(f"  beta = {beta:+.2f}: {100 * area:5.2f} %")
    print(f"figure written to {args.out}")


if __name__ == "__main__":
    main()
