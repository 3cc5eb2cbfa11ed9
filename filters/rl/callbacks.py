"""The callbacks of a training run: safety figures to TensorBoard, checkpoints, a progress bar.

:class:`SafetyLogger` reads the ``info["safety_episode"]`` that
:mod:`filters.rl.episode_statistics` reports at each episode's end, logs it under ``safety/*`` and
keeps the totals for the run's summary; :func:`training_callbacks` puts it together with SB3's
``CheckpointCallback`` and :class:`ProgressBar`.
"""

from __future__ import annotations

from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback

__all__ = ["ProgressBar", "SafetyLogger", "training_callbacks"]


class SafetyLogger(BaseCallback):
    """Log per-episode safety figures to TensorBoard and keep totals for the summary."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes = self.failures = self.successes = 0
        self.safe_starts = self.safe_start_failures = 0
        #: safe starts that stayed recoverable (no β change put them inside the new tube), and their failures
        self.recoverable_starts = self.recoverable_failures = 0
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
                if stats.get("recoverable"):
                    self.recoverable_starts += 1
                    self.recoverable_failures += int(stats["failure"])
            self.successes += int(stats["success"])
            self.returns.append(float(info["episode"]["r"]))
            self.logger.record_mean("safety/episode_cost", stats["cost"])
            self.logger.record_mean("safety/filtered_fraction", stats["filtered_fraction"])
            self.logger.record_mean("safety/failure_rate", float(stats["failure"]))
            self.logger.record("safety/failures_total", self.failures)
            self.logger.record("safety/episodes_total", self.episodes)
            self.logger.record("safety/failures_from_safe_starts", self.safe_start_failures)
            self.logger.record("safety/recoverable_safe_starts", self.recoverable_starts)
            self.logger.record("safety/failures_from_recoverable_starts", self.recoverable_failures)
        return True


class ProgressBar(BaseCallback):
    """A tqdm bar over the timesteps."""

    def __init__(self, timesteps: int, enabled: bool = True) -> None:
        super().__init__()
        self.timesteps, self.enabled = timesteps, enabled

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=self.timesteps, disable=not self.enabled, desc="timesteps", dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def training_callbacks(
    out: Path, timesteps: int, checkpoint_every: int, progress: bool
) -> tuple[SafetyLogger, CallbackList]:
    """The safety logger (whose totals go into the summary) and all of a run's callbacks in one list;
    checkpoints go to ``out/checkpoints`` every ``checkpoint_every`` calls (at least 1)."""
    logger = SafetyLogger()
    checkpoints = CheckpointCallback(save_freq=max(1, checkpoint_every), save_path=str(out / "checkpoints"))
    return logger, CallbackList([logger, checkpoints, ProgressBar(timesteps, progress)])
