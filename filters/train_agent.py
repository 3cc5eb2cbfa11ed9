"""Train a Stable-Baselines3 agent under the safety filter.

    python -m filters.train_agent --scenario air3d --algo ppo --filter adaptive --timesteps 100000 --out DIR

The agent acts in the scenario's environment (the same settings as the rollout evaluation),
wrapped by :class:`~filters.SafetyFilterWrapper` in ``nominal`` or ``adaptive`` mode, or not at
all (``none``). TensorBoard logs (``DIR/tb``) carry SB3's return and length plus ``safety/*``:
cost, collisions (or crashes), and the fraction of filtered steps. Checkpoints go to
``DIR/checkpoints``; the final agent to ``DIR/agent.zip``; a summary to ``DIR/summary.json``.

How the learner sees the filtered action
----------------------------------------
SB3 stores the action the *policy* chose. For on-policy PPO that is the right thing: the
filter is part of the environment the policy acts in, and PPO's likelihood ratios need the
policy's own sample. For off-policy SAC we store the action the filter *applied*: the replay
buffer then holds transitions (s, a_applied, r, s') that really happened, so the critic learns
what the applied action does and the actor is not credited for the filter's interventions.
``--intervention-penalty c`` subtracts c from the reward on every step the filter overrides,
which teaches the policy to stay away from the tube's boundary itself (off by default).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import safe_envs  # noqa: F401
from filters.evaluate import SCENARIOS
from filters.safety_filter import SafetyFilterWrapper
from filters.value_function import ValueFunction, load_value_function

FILTER_MODES = ("none", "nominal", "adaptive")


class SafetyEpisodeStats(gym.Wrapper):
    """Accumulate an episode's safety figures and report them in the final step's ``info``.

    Also applies the optional intervention penalty to the reward the learner sees.
    """

    def __init__(
        self,
        env: gym.Env,
        failure_flag: str,
        intervention_penalty: float = 0.0,
        value_function: ValueFunction | None = None,
    ):
        super().__init__(env)
        self.failure_flag = failure_flag
        self.intervention_penalty = float(intervention_penalty)
        self.value_function = value_function
        self._reset_stats()

    def _reset_stats(self) -> None:
        self.cost, self.failure, self.filtered, self.steps = 0.0, False, 0, 0
        self.started_safe: bool | None = None

    def reset(self, **kwargs):
        self._reset_stats()
        observation, info = self.env.reset(**kwargs)
        if self.value_function is not None:
            # does the certified set (V beyond the filter's default threshold, at the true β) hold the start?
            from filters.safety_filter import default_threshold

            vf, core = self.value_function, self.env.unwrapped
            margin = (1.0 if vf.problem == "avoid" else -1.0) * core.safety_value(vf, core.beta)
            self.started_safe = bool(margin > default_threshold(vf))
        return observation, info

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        self.cost += float(info.get("cost", 0.0))
        self.failure |= bool(info.get(self.failure_flag, False))
        active = bool(info.get("filter_active", False))
        self.filtered += int(active)
        if active:
            reward -= self.intervention_penalty
        if terminated or truncated:
            info["safety_episode"] = {
                "cost": self.cost,
                "failure": self.failure,
                "filtered_fraction": self.filtered / self.steps,
                "started_safe": self.started_safe,
                "success": bool(info.get(SCENARIO_SUCCESS.get(self.failure_flag, ""), False)),
            }
        return observation, reward, terminated, truncated, info


SCENARIO_SUCCESS = {spec.failure: spec.success for spec in SCENARIOS.values()}


def make_env(
    scenario: str,
    filter_mode: str,
    vf: ValueFunction | None,
    intervention_penalty: float = 0.0,
    threshold: float | None = None,
    normalize_actions: bool = False,
) -> gym.Env:
    """One training env: the scenario's env, the filter (unless ``none``), the safety statistics.

    ``normalize_actions`` lets the agent act in [−1, 1] (rescaled to the env's bounds before the
    filter sees the action): PPO's Gaussian policy starts with unit spread and cannot explore a
    ±250 thrust box otherwise.
    """
    from stable_baselines3.common.monitor import Monitor

    spec = SCENARIOS[scenario]
    kwargs = dict(spec.env_kwargs)
    if spec.needs_value_function_in_env:
        kwargs["value_function"] = vf
    env = gym.make(spec.env_id, **kwargs)
    if filter_mode != "none":
        env = SafetyFilterWrapper(env, vf, mode=filter_mode, threshold=threshold)
    env = SafetyEpisodeStats(env, spec.failure, intervention_penalty, vf)
    if normalize_actions and not acts_in_unit_box(env.action_space):
        unit = np.ones(env.action_space.shape, dtype=np.float32)
        env = gym.wrappers.RescaleAction(env, -unit, unit)
    return Monitor(env)


def acts_in_unit_box(space: gym.Space) -> bool:
    """Whether a Box action space already is [−1, 1]ⁿ."""
    return bool(np.all(space.low == -1.0) and np.all(space.high == 1.0))


def rescale_from_unit_box(actions: np.ndarray, space: gym.Space) -> np.ndarray:
    """Map actions in [−1, 1] onto the Box ``space`` (what ``RescaleAction`` does in training)."""
    unit = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    return (space.low + (unit + 1.0) * 0.5 * (space.high - space.low)).astype(np.float32)


def _filtered_sac_class():
    from stable_baselines3 import SAC

    class FilteredSAC(SAC):
        """SAC that stores the action the safety filter applied, where it intervened."""

        def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos):
            buffer_action = np.array(buffer_action, copy=True)
            for index, info in enumerate(infos):
                if info.get("filter_active"):
                    buffer_action[index] = self.policy.scale_action(np.asarray(info["applied_action"]))
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)

    return FilteredSAC


def algorithm_class(name: str):
    from stable_baselines3 import PPO

    if name == "ppo":
        return PPO
    if name == "sac":
        return _filtered_sac_class()
    raise ValueError(f"unknown algorithm {name!r}; expected 'ppo' or 'sac'")


def load_agent(path: str | Path):
    """Load a saved agent (PPO or SAC) from its zip file or its training folder."""
    from stable_baselines3 import PPO

    path = Path(path)
    if path.is_dir():
        path = path / "agent.zip"
    if not path.exists():
        raise FileNotFoundError(f"no saved agent at {path}")
    summary = path.parent / "summary.json"
    algo = json.loads(summary.read_text())["algo"] if summary.exists() else "ppo"
    return (PPO if algo == "ppo" else _filtered_sac_class()).load(path, device="cpu")


def _callbacks(out: Path, timesteps: int, checkpoint_every: int, progress: bool):
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from tqdm import tqdm

    class SafetyLogger(BaseCallback):
        """Log per-episode safety figures to TensorBoard and keep totals for the summary."""

        def __init__(self):
            super().__init__()
            self.episodes = self.failures = self.successes = 0
            self.safe_starts = self.safe_start_failures = 0
            self.returns: list[float] = []

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                stats = info.get("safety_episode")
                if stats is None:
                    continue
                self.episodes += 1
                self.failures += int(stats["failure"])
                if stats["started_safe"]:
                    self.safe_starts += 1
                    self.safe_start_failures += int(stats["failure"])
                self.successes += int(stats["success"])
                self.returns.append(float(info["episode"]["r"]))
                self.logger.record_mean("safety/episode_cost", stats["cost"])
                self.logger.record_mean("safety/filtered_fraction", stats["filtered_fraction"])
                self.logger.record_mean("safety/failure_rate", float(stats["failure"]))
                self.logger.record("safety/failures_total", self.failures)
                self.logger.record("safety/episodes_total", self.episodes)
                self.logger.record("safety/failures_from_safe_starts", self.safe_start_failures)
            return True

    class Progress(BaseCallback):
        def _on_training_start(self) -> None:
            self.bar = tqdm(total=timesteps, disable=not progress, desc="timesteps", dynamic_ncols=True)

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    logger = SafetyLogger()
    checkpoints = CheckpointCallback(save_freq=max(1, checkpoint_every), save_path=str(out / "checkpoints"))
    return logger, CallbackList([logger, checkpoints, Progress()])


def train(
    scenario: str,
    algo: str,
    filter_mode: str,
    timesteps: int,
    out: str | Path,
    n_envs: int = 4,
    seed: int = 0,
    intervention_penalty: float = 0.0,
    model: str | None = None,
    progress: bool = True,
    algo_kwargs: dict[str, Any] | None = None,
    threshold: float | None = None,
) -> dict[str, Any]:
    """Train, save and summarise one agent; returns the summary (``algo_kwargs`` go to the SB3 class)."""
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.vec_env import DummyVecEnv

    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of {sorted(SCENARIOS)}")
    if filter_mode not in FILTER_MODES:
        raise ValueError(f"unknown filter {filter_mode!r}; expected one of {FILTER_MODES}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    needs_model = filter_mode != "none" or SCENARIOS[scenario].needs_value_function_in_env
    vf = load_value_function(model or scenario, expected_scenario=scenario) if needs_model else None
    normalize = algo == "ppo"  # SAC squashes into the bounds itself
    env = DummyVecEnv(
        [lambda: make_env(scenario, filter_mode, vf, intervention_penalty, threshold, normalize)] * n_envs
    )
    env.seed(seed)
    cls = algorithm_class(algo)
    agent = cls("MlpPolicy", env, seed=seed, verbose=0, device="cpu", **(algo_kwargs or {}))
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:
        print("tensorboard is not installed: logging to CSV only (pip install tensorboard)")
    agent.set_logger(configure(str(out / "tb"), formats))
    safety, callbacks = _callbacks(
        out, timesteps, checkpoint_every=max(1000, timesteps // 10) // n_envs, progress=progress
    )
    start = time.perf_counter()
    agent.learn(total_timesteps=timesteps, callback=callbacks)
    wall_clock = time.perf_counter() - start
    agent.save(out / "agent.zip")
    summary = {
        "scenario": scenario,
        "algo": algo,
        "filter": filter_mode,
        "timesteps": int(agent.num_timesteps),
        "episodes": safety.episodes,
        "failures_during_training": safety.failures,
        "failure_kind": SCENARIOS[scenario].failure,
        "safe_start_episodes": safety.safe_starts,
        "failures_from_safe_starts": safety.safe_start_failures,
        "successes_during_training": safety.successes,
        "mean_return_last_100": float(np.mean(safety.returns[-100:])) if safety.returns else float("nan"),
        "wall_clock_s": round(wall_clock, 1),
        "n_envs": n_envs,
        "seed": seed,
        "intervention_penalty": intervention_penalty,
        "threshold": threshold,
        "value_function": None if vf is None else str(vf.directory),
        "normalized_actions": normalize,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    env.close()
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="air3d", choices=sorted(SCENARIOS))
    parser.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    parser.add_argument("--filter", default="adaptive", choices=FILTER_MODES)
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--out", required=True)
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--intervention-penalty", type=float, default=0.0)
    parser.add_argument("--model", default=None, help="value-function folder (default: the shipped model)")
    parser.add_argument("--threshold", type=float, default=None, help="filter threshold (default: the model's)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    summary = train(
        args.scenario,
        args.algo,
        args.filter,
        args.timesteps,
        args.out,
        args.n_envs,
        args.seed,
        args.intervention_penalty,
        args.model,
        progress=not args.no_progress,
        threshold=args.threshold,
    )
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
