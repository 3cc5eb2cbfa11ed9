"""Train PPO agents with no filter, the nominal filter and the adaptive filter; evaluate each in all three settings.
Then, in the same run, PPO's training throughput under the filter on the native vector env.

    python benchmarks/rl_under_filter.py --scenario air3d --timesteps 100000 --episodes 200 [--out agents]
    python benchmarks/rl_under_filter.py --throughput-only [--throughput-timesteps 32768] [--throughput-rounds 2]

Prints the README's results table: failures (collisions or crashes) during training and at
evaluation, task success, mean return and training wall-clock.

**Throughput.** PPO steps/s (``filters.rl.train_agent.train``, the timesteps of ``learn`` over its
wall-clock, SB3's updates included) with ``--throughput-envs`` envs (16), in three settings:

- (a) N single envs, each under ``SafetyFilterWrapper`` (adaptive), in SB3's ``DummyVecEnv``
  (``--vector single``: one filter query per env per step);
- (b) the native vector env, unfiltered (``--vector native --filter none``);
- (c) the native vector env under ``SafetyFilterVectorWrapper`` (adaptive: one batched query for
  all N per step).

It prints c/b (what the filter costs on the vector env; target ≥ 0.95) and c/a (the vector env
under the filter against N filtered single envs; target ≥ 1.3). The settings run in interleaved
rounds (a b c, then c b a, …), each with the same seed and PPO settings (``--throughput-n-steps``,
SB3's other defaults; PPO's per-sample mix of collection and update does not depend on
``n_steps``), and each setting's best round is reported next to all rounds: on a shared machine
the load drifts between runs. Steps per CPU second (this process's, in ``learn``) are printed
beside them: on a loaded machine they vary less than the wall-clock rates. Since b and c run next
to each other in every round, c/b is also printed within each round, with the median over rounds
(on this 2-core machine single 8,192-step runs still spread by about ±10 %).

**Paired c/b** (``--paired-chunks K``, after the rounds): the host's load drifts over minutes, by
more than the filter costs, so a ratio of whole runs resolves it badly. One PPO agent on the
unfiltered vector env (b) and one under the vector filter (c), built as ``train`` builds them
(:func:`filters.rl.env_factories.make_vector_env`, actions in [−1, 1], the same seed; no callbacks),
then learn in turns, one rollout of ``n_steps`` × N steps and its update at a time (b c, then c b,
…), K times each; c/b is the ratio of their summed times, with the median over pairs and a
bootstrap 95 % interval over pairs. torch runs on
``--threads`` threads (1: SB3's small networks gain nothing from more, and contend with other
processes for them).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from filters.assurance.evaluate import MODES, evaluate
from filters.model.value_function import load_value_function
from filters.rl.agents import agent_policy, algorithm_class
from filters.rl.env_factories import make_vector_env
from filters.rl.train_agent import train
from safe_envs import get_scenario, scenario_names

#: (label, vector mode, filter mode, description) of the throughput settings
THROUGHPUT_SETTINGS = (
    ("a", "single", "adaptive", "N single envs, each filtered, in a DummyVecEnv"),
    ("b", "native", "none", "native vector env, unfiltered"),
    ("c", "native", "adaptive", "native vector env, vector filter (adaptive)"),
)


def results_table(args: argparse.Namespace) -> None:
    """Train with each filter mode, evaluate each agent under each, print the README's table."""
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


def ppo_throughput(
    scenario: str, n_envs: int, timesteps: int, n_steps: int, rounds: int, seed: int = 0
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """PPO steps per wall-clock second and per CPU second of each throughput setting, one entry
    per round (interleaved rounds)."""
    rates: dict[str, list[float]] = {label: [] for label, *_ in THROUGHPUT_SETTINGS}
    cpu_rates: dict[str, list[float]] = {label: [] for label, *_ in THROUGHPUT_SETTINGS}
    with tempfile.TemporaryDirectory() as scratch:
        # warm-up: the first learn() of a process pays one-off costs that no setting should carry
        train(
            scenario,
            "ppo",
            "adaptive",
            64,
            Path(scratch) / "warmup",
            n_envs=2,
            progress=False,
            algo_kwargs={"n_steps": 32, "batch_size": 64},
        )
        for round_index in range(rounds):
            order = THROUGHPUT_SETTINGS if round_index % 2 == 0 else THROUGHPUT_SETTINGS[::-1]
            for label, vector, filter_mode, _ in order:
                summary = train(
                    scenario,
                    "ppo",
                    filter_mode,
                    timesteps,
                    Path(scratch) / f"{label}{round_index}",
                    n_envs=n_envs,
                    seed=seed,
                    progress=False,
                    algo_kwargs={"n_steps": n_steps},
                    vector=vector,
                )
                rates[label].append(summary["steps_per_second"])
                cpu_rates[label].append(summary["timesteps"] / max(summary["cpu_time_s"], 0.1))
                print(
                    f"  round {round_index + 1}, ({label}) {vector}/{filter_mode}: "
                    f"{summary['steps_per_second']:,.0f} steps/s ({cpu_rates[label][-1]:,.0f} per CPU second)",
                    flush=True,
                )
    return rates, cpu_rates


def paired_seconds(
    scenario: str, n_envs: int, n_steps: int, chunks: int, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Seconds of each of ``chunks`` turns of b (unfiltered) and c (adaptive filter) on the native
    vector env: one rollout of ``n_steps`` × ``n_envs`` steps and its PPO update per turn, the two
    agents taking turns (b c, c b, …) after one warm-up turn each. Also the seconds per vector step
    spent in the env's step (the vector env, the filter, the statistics and the adapter), per agent."""
    vf = load_value_function(scenario)
    agents, in_env = {}, {}
    for label, filter_mode in (("b", "none"), ("c", "adaptive")):
        env = make_vector_env(scenario, filter_mode, vf, n_envs, normalize_actions=True)
        env.seed(seed)
        in_env[label] = [0.0, 0]
        step_wait = env.step_wait

        def timed_step_wait(step_wait=step_wait, totals=in_env[label]):
            start = time.perf_counter()
            result = step_wait()
            totals[0] += time.perf_counter() - start
            totals[1] += 1
            return result

        env.step_wait = timed_step_wait
        agents[label] = algorithm_class("ppo")("MlpPolicy", env, seed=seed, verbose=0, device="cpu", n_steps=n_steps)
    turn = n_steps * n_envs
    for label, agent in agents.items():
        agent.learn(turn)
        in_env[label][:] = [0.0, 0]
    seconds: dict[str, list[float]] = {label: [] for label in agents}
    for index in range(chunks):
        for label in ("b", "c") if index % 2 == 0 else ("c", "b"):
            start = time.perf_counter()
            agents[label].learn(turn, reset_num_timesteps=False)
            seconds[label].append(time.perf_counter() - start)
    for agent in agents.values():
        agent.get_env().close()
    per_step = {label: total / max(count, 1) for label, (total, count) in in_env.items()}
    return {label: np.array(values) for label, values in seconds.items()}, per_step


def print_paired(args: argparse.Namespace) -> None:
    seconds, in_env = paired_seconds(
        args.scenario, args.throughput_envs, args.throughput_n_steps, args.paired_chunks, args.seed
    )
    b, c = seconds["b"], seconds["c"]
    turn = args.throughput_n_steps * args.throughput_envs
    rng = np.random.default_rng(0)
    draws = rng.integers(0, len(b), (2000, len(b)))
    interval = np.percentile(b[draws].sum(axis=1) / c[draws].sum(axis=1), [2.5, 97.5])
    steps = args.paired_chunks * args.throughput_n_steps
    print(
        f"\npaired c/b = {b.sum() / c.sum():.3f} (target ≥ 0.95; bootstrap 95 % {interval[0]:.3f}–{interval[1]:.3f}; "
        f"median over pairs {float(np.median(b / c)):.3f}; {args.paired_chunks} turns of {turn:,} steps each; "
        f"b {len(b) * turn / b.sum():,.0f} steps/s, c {len(c) * turn / c.sum():,.0f})"
    )
    print(
        f"per {args.throughput_envs}-env step: b {1e3 * b.sum() / steps:.2f} ms, c {1e3 * c.sum() / steps:.2f} ms; "
        f"of which in the env's step b {1e3 * in_env['b']:.2f} ms, c {1e3 * in_env['c']:.2f} ms"
    )


def print_throughput(args: argparse.Namespace) -> None:
    print(
        f"\nPPO training throughput on {args.scenario}, {args.throughput_envs} envs, {args.throughput_timesteps:,} "
        f"timesteps per run (n_steps={args.throughput_n_steps}, SB3's other defaults), torch threads "
        f"{torch.get_num_threads()}, {args.throughput_rounds} interleaved round(s)",
        flush=True,
    )
    rates, cpu_rates = ppo_throughput(
        args.scenario,
        args.throughput_envs,
        args.throughput_timesteps,
        args.throughput_n_steps,
        args.throughput_rounds,
        args.seed,
    )
    best = {label: max(values) for label, values in rates.items()}
    cpu = {label: max(values) for label, values in cpu_rates.items()}

    def rounds(values: list[float]) -> str:
        return ", ".join(f"{value:,.0f}" for value in values)

    print("\n| setting | PPO steps/s (best round) | all rounds | steps per CPU second (best; all) |")
    print("|---|---|---|---|")
    for label, _, _, description in THROUGHPUT_SETTINGS:
        print(
            f"| ({label}) {description} | {best[label]:,.0f} | {rounds(rates[label])} | "
            f"{cpu[label]:,.0f}; {rounds(cpu_rates[label])} |"
        )
    # b and c run next to each other in every round (a b c, then c b a): each ratio pairs two runs
    # made under nearly the same load, where the best rounds of each may come from different loads
    paired = sorted(c / b for b, c in zip(rates["b"], rates["c"], strict=True))
    print(
        f"\nc/b = {best['c'] / best['b']:.3f} (target ≥ 0.95; per CPU second {cpu['c'] / cpu['b']:.3f}; "
        f"within each round {', '.join(f'{ratio:.3f}' for ratio in paired)}, median {float(np.median(paired)):.3f}): "
        "what the filter costs on the vector env"
    )
    print(
        f"c/a = {best['c'] / best['a']:.3f} (target ≥ 1.3; per CPU second {cpu['c'] / cpu['a']:.3f}): "
        "the vector env under the filter against N filtered single envs"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d", choices=scenario_names())
    parser.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="agents")
    parser.add_argument("--throughput-only", action="store_true", help="skip the results table")
    parser.add_argument("--no-throughput", action="store_true", help="skip the throughput measurement")
    parser.add_argument("--throughput-envs", type=int, default=16)
    parser.add_argument("--throughput-timesteps", type=int, default=32_768)
    parser.add_argument("--throughput-n-steps", type=int, default=2048, help="PPO's n_steps (SB3's default)")
    parser.add_argument("--throughput-rounds", type=int, default=1, help="interleaved rounds of whole runs (0: none)")
    parser.add_argument(
        "--paired-chunks", type=int, default=0, help="turns per agent of the paired c/b measurement (0: none)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    args = parser.parse_args()
    if args.paired_chunks < 0 or args.throughput_rounds < 0:
        parser.error("--paired-chunks and --throughput-rounds must be 0 or more")
    if args.throughput_only and args.no_throughput:
        parser.error("--throughput-only and --no-throughput leave nothing to run")
    torch.set_num_threads(args.threads)
    if not args.throughput_only:
        results_table(args)
    if not args.no_throughput:
        if args.throughput_rounds:
            print_throughput(args)
        if args.paired_chunks:
            print_paired(args)


if __name__ == "__main__":
    main()
