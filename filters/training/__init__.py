"""Self-supervised training of a parameter-conditioned value function on the HJI variational
inequality (DeepReach's loss with β as virtual states of zero dynamics).

The modules, one job each: ``settings`` (:class:`TrainConfig` and its checks), ``sampling`` (the
batches), ``loss`` (the HJI residual), ``checkpoint`` (what a run keeps to resume), ``fine_tuning``
(starting from a saved model), ``trainer`` (the loop), ``export`` (the model folder) and ``cli``.
"""

from filters.training.cli import main
from filters.training.export import export_model
from filters.training.loss import hji_residual
from filters.training.settings import TrainConfig, build_network, default_config
from filters.training.trainer import Trainer

__all__ = ["TrainConfig", "Trainer", "build_network", "default_config", "export_model", "hji_residual", "main"]
