"""Pygame plumbing shared by the environments' ``render()`` and ``close()``.

Each env keeps its own drawing code, as in gymnasium's classic-control envs; these helpers only
open the window (or off-screen surface), show a finished frame and close pygame again. An env
using them has ``render_mode``, ``metadata["render_fps"]``, ``screen`` and ``clock`` attributes.
pygame is imported inside the functions, so that importing an env does not need it.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.error import DependencyNotInstalled


def warn_no_render_mode(env: gym.Env, message: str | None = None) -> None:
    """Warn that ``render()`` was called without a render_mode (gymnasium's wording unless ``message``)."""
    if message is None:
        assert env.spec is not None
        message = (
            "You are calling render method without specifying any render mode. "
            "You can specify the render_mode at initialization, "
            f'e.g. gym.make("{env.spec.id}", render_mode="rgb_array")'
        )
    gym.logger.warn(message)


def import_pygame(requirement: str = "gymnasium[classic_control]") -> tuple[ModuleType, ModuleType]:
    """Import and return ``(pygame, pygame.gfxdraw)``; if missing, say to ``pip install requirement``."""
    try:
        import pygame
        from pygame import gfxdraw
    except ImportError as error:
        raise DependencyNotInstalled(f'pygame is not installed, run `pip install "{requirement}"`') from error
    return pygame, gfxdraw


def ensure_screen(env: gym.Env, width: int, height: int, *, always_init_display: bool = False) -> None:
    """Create ``env.screen`` (a window for "human", a Surface for "rgb_array") and ``env.clock`` if missing.

    The display module is initialised for "human" only, or for both modes with ``always_init_display``.
    """
    import pygame

    if env.screen is None:
        if always_init_display or env.render_mode == "human":
            pygame.display.init()
        if env.render_mode == "human":
            env.screen = pygame.display.set_mode((width, height))
        else:
            env.screen = pygame.Surface((width, height))
    if env.clock is None:
        env.clock = pygame.time.Clock()


def present(env: gym.Env, surface: Any) -> np.ndarray | None:
    """Blit ``surface`` onto ``env.screen``; show it at ``render_fps`` ("human") or return it as an RGB array."""
    import pygame

    env.screen.blit(surface, (0, 0))
    if env.render_mode == "human":
        pygame.event.pump()
        env.clock.tick(env.metadata["render_fps"])
        pygame.display.flip()
        return None
    return np.transpose(np.array(pygame.surfarray.pixels3d(env.screen)), axes=(1, 0, 2))


def close_screen(env: gym.Env) -> bool:
    """Quit pygame and drop ``env.screen`` if a screen is open; return whether one was."""
    if env.screen is None:
        return False
    import pygame

    pygame.display.quit()
    pygame.quit()
    env.screen = None
    return True
