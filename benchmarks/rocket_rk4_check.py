"""The rocket model's promise, checked by a simulator it did not write: RK4, fine steps, the ground.

    python benchmarks/rocket_rk4_check.py [--model PATH] [--starts 3000] [--dt 0.001] [--region env_starts]

From states the model certifies as reachable (V < δ at τ = 1 s, the certified level), the
rocket flies the model's own reach controller u*(∇V) at the time left (zero-order hold over each
step) with a classical RK4 integrator of the planar-rocket equations written out here (not the
system description's). A start counts as a **miss** if the rocket touches the ground (z ≤ 0)
outside the pad region before it reaches the target set, or has not reached it after 1 s.
Reported: misses with a 95 % Wilson interval, split by cause.

``--level L``: the starts the model calls reachable at level L instead (``--level 0``: every box
state with V < 0, the model's optimism that the rollout validation's false-"reachable" rate measures).

``--region env_starts``: the starts are the env's own (``ParamRocketLanding-v0``'s reset), those
below the level of the model's certificate over that region (``region_certifications``), instead
of the whole box below the box certificate's level.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from filters import load_value_function
from filters.assurance.regions import named_region
from filters.assurance.sampling import sample_accepted
from filters.assurance.statistics import wilson_interval

GRAVITY, ALPHA, HALF_WIDTH, PAD_HEIGHT = 9.81, 0.3, 20.0, 20.0


def rocket_rates(state: np.ndarray, thrust: np.ndarray) -> np.ndarray:
    """ÿ = u1 cos θ − u2 sin θ, z̈ = u1 sin θ + u2 cos θ − g, θ̈ = α u1 (the reference implementation's rocket)."""
    theta = state[:, 2]
    u1, u2 = thrust[:, 0], thrust[:, 1]
    return np.stack(
        [
            state[:, 3],
            state[:, 4],
            state[:, 5],
            u1 * np.cos(theta) - u2 * np.sin(theta),
            u1 * np.sin(theta) + u2 * np.cos(theta) - GRAVITY,
            ALPHA * u1,
        ],
        axis=1,
    )


def rk4_step(state: np.ndarray, thrust: np.ndarray, dt: float) -> np.ndarray:
    k1 = rocket_rates(state, thrust)
    k2 = rocket_rates(state + 0.5 * dt * k1, thrust)
    k3 = rocket_rates(state + 0.5 * dt * k2, thrust)
    k4 = rocket_rates(state + dt * k3, thrust)
    return state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="rocket_landing")
    parser.add_argument("--starts", type=int, default=3000)
    parser.add_argument("--dt", type=float, default=0.001)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--region", choices=["box", "env_starts"], default="box", help="where the starts come from")
    parser.add_argument("--level", type=float, default=None, help="V below this level (default: the certified one)")
    args = parser.parse_args()
    vf = load_value_function(args.model, expected_scenario="rocket_landing")
    level = vf.certified_level
    if args.region != "box":
        level = vf.metadata.get("region_certifications", {}).get(args.region, {}).get("level")
    if args.level is not None:
        level = args.level
    if level is None:
        parser.error(
            f"the model has no certified level over {args.region!r}: run python -m filters.assurance.verify "
            f"rocket_landing --certify --region {args.region} first"
        )
    begin = time.perf_counter()
    region = None if args.region == "box" else named_region(args.region, vf)
    states, params = sample_accepted(vf, args.starts, -level, np.random.default_rng(args.seed), region=region)
    pad = params[:, 0]
    x = states.copy()
    reached = np.zeros(len(x), dtype=bool)
    grounded = np.zeros(len(x), dtype=bool)
    steps = int(round(vf.horizon / args.dt))
    query = vf.with_options(outside_states="extrapolate")
    for k in range(steps):
        live = ~(reached | grounded)
        if not live.any():
            break
        tau = max(vf.horizon - k * args.dt, 0.0)
        thrust = query.optimal_control(x[live], params[live], horizon=tau)
        x[live] = rk4_step(x[live], thrust, args.dt)
        x[:, 2] = (x[:, 2] + np.pi) % (2 * np.pi) - np.pi
        on_pad = (np.abs(x[:, 0] - pad) <= HALF_WIDTH) & (x[:, 1] <= PAD_HEIGHT)
        touched = x[:, 1] <= 0
        reached |= live & on_pad & ~(touched & (np.abs(x[:, 0] - pad) > HALF_WIDTH))
        grounded |= live & ~reached & touched
    late = ~(reached | grounded)
    misses = grounded | late
    k, n = int(misses.sum()), len(misses)
    low, high = wilson_interval(k, n)
    kind = "reachable" if args.level is not None else "certified-reachable"
    print(
        f"{n} {kind} starts of the {args.region} region (V < {level:+.3f}), u* at the time left, "
        f"RK4 at dt = {args.dt}: "
        f"misses {k} ({100 * k / n:.2f} %, 95 % CI {100 * low:.2f}–{100 * high:.2f} %): "
        f"{int(grounded.sum())} on the ground off the pad, {int(late.sum())} not there after {vf.horizon:g} s "
        f"({time.perf_counter() - begin:.0f} s)"
    )


if __name__ == "__main__":
    main()
