"""Self-supervised training of a parameter-conditioned value function on the HJI variational
inequality (DeepReach's loss with β as virtual states of zero dynamics)."""

from filters.training.trainer import (
    TrainConfig,
    Trainer,
    build_network,
    default_config,
    export_model,
    hji_residual,
    main,
)

__all__ = ["TrainConfig", "Trainer", "build_network", "default_config", "export_model", "hji_residual", "main"]
