"""Train PPO agents with no filter, the nominal filter and the adaptive filter; evaluate each in all three settings.

    python benchmarks/rl_under_filter.py --scenario air3d --timesteps 100000 --episodes 200 [--out agents]

Prints the README's results table: failures (collisions or crashes) during training and at
evaluation, task success, mean return and training wall-clock.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from filters.assurance.evaluate import MODES, evaluate
from filters.model.value_function import load_value_function
from filters.rl.agents import agent_policy
from filters.rl.train_agent import train
from safe_envs import get_scenario, scenario_names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d", choices=scenario_names())
    parser.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="agents")
    args = parser.parse_args()

    vf = load_value_function(args.scenario)
    failure = get_scenario(args.scenario).failure_key
    rows = []
    for training_filter in MODES:
        folder = Path(args.out) / f"{args.scenario}_{args.algo}_{training_filter}"
        summary = train(
            args.scenario, args.algo, training_filter, args.timesteps, folder, seed=args.seed, progress=False
        )
        summaries, _ = evaluate(
            args.scenario, args.episodes, vf, seed=10_000 + args.seed, policy=agent_policy(str(folder)), progress=False
        )
        (folder / "evaluation.json").write_text(json.dumps(summaries, indent=2) + "\n")
        for evaluation_filter, s in summaries.items():
            rows.append((training_filter, summary, evaluation_filter, s))
        print(f"trained and evaluated {folder}", flush=True)

    print(
        f"\n{args.algo.upper()} on {args.scenario}, {args.timesteps:,} timesteps per agent, "
        f"{args.episodes} evaluation episodes per setting (the same seeds)\n"
    )
    print(
        f"| trained with | {failure}s in training (episodes; from safe starts) | training wall-clock | "
        f"evaluated with | {failure} rate (95 % CI) | {failure} rate, safe starts | task success | mean return |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for training_filter, summary, evaluation_filter, s in rows:
        print(
            f"| {training_filter} | {summary['failures_during_training']} ({summary['episodes']}; "
            f"{summary['failures_from_safe_starts']}) | "
            f"{summary['wall_clock_s']:.0f} s | {evaluation_filter} | {100 * s['failure_rate']:.1f} % "
            f"({100 * s['failure_ci_low']:.1f}–{100 * s['failure_ci_high']:.1f}) | "
            f"{100 * s['safe_start_failure_rate']:.1f} % of {s['safe_start_episodes']} | "
            f"{100 * s['success_rate']:.1f} % | {s['mean_return']:.2f} |"
        )


if __name__ == "__main__":
    main()
