"""How the human–robot env draws itself: a top view of the workspace with the human's FRT.

:func:`draw_top_view` is what ``ParamHumanRobotEnv._draw`` returns: the robot (an orange
triangle), the human (a blue dot in its 0.3 m collision circle) and its goal, the obstacle, the
robot's goal and, where the env holds a value function, the FRT at the look-ahead
(:func:`frt_image`), tinted from pale (b = 0) to deep blue (b = 1) by the belief.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: the FRT image's cells per side
FRT_CELLS = 41


def frt_image(env: Any, workspace: float) -> np.ndarray | None:
    """RGB (41, 41, 3) of the env's FRT at its look-ahead horizon (V < 0), tinted by its belief;
    None without a value function. ``workspace``: the half-width of the square drawn."""
    if env.value_function is None:
        return None
    axis = -workspace + (np.arange(FRT_CELLS) + 0.5) * (2 * workspace / FRT_CELLS)  # cell centres
    grid_x, grid_y = np.meshgrid(axis, axis, indexing="ij")
    points = np.stack([grid_x.ravel(), grid_y.ravel()], axis=1)
    value = env.value_function.with_options(clamp_beta=True).value(points, env.beta, horizon=env.lookahead)
    inside = (value < 0).reshape(FRT_CELLS, FRT_CELLS)
    unsure, confident = np.array([190.0, 215.0, 245.0]), np.array([60.0, 100.0, 200.0])
    tint = (1 - env.belief) * unsure + env.belief * confident
    image = np.where(inside[..., None], tint, 255.0)
    return image[:, ::-1].astype(np.uint8)  # x along columns of the surface, y upwards


def draw_top_view(env: Any, pygame: Any, gfxdraw: Any, workspace: float) -> Any:
    """Top view: robot (triangle), human (circle) with its goal, obstacle, robot goal, FRT; a
    pygame surface of ``env.screen_dim`` pixels a side showing [−workspace, workspace]²."""
    screen_dim = env.screen_dim
    scale = screen_dim / (2 * workspace)
    to_px = lambda x, y: (int(round((x + workspace) * scale)), int(round((workspace - y) * scale)))
    surf = pygame.Surface((screen_dim, screen_dim))
    surf.fill((255, 255, 255))

    frt = frt_image(env, workspace)
    if frt is not None:
        tube = pygame.transform.scale(pygame.surfarray.make_surface(frt), (screen_dim, screen_dim))
        surf.blit(tube, (0, 0))

    def disc(center, radius, color, filled=True):
        cx, cy = to_px(*center)
        r = max(1, int(radius * scale))
        if filled:
            gfxdraw.filled_circle(surf, cx, cy, r, color)
        gfxdraw.aacircle(surf, cx, cy, r, color)

    disc(env.robot_goal, env.goal_radius, (255, 200, 120))
    disc(env.human_goal, 0.15, (150, 180, 255))
    if env.obstacle_radius > 0:
        disc(env.obstacle_center, env.obstacle_radius, (40, 40, 40))
    disc(env.human, env.collision_radius, (90, 90, 90), filled=False)
    disc(env.human, 0.08, (30, 70, 200))

    x, y, theta = env.robot
    corners = np.array([[0.15, 0.0], [-0.09, 0.08], [-0.09, -0.08]])
    rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    points = [to_px(*(corner + (x, y))) for corner in corners @ rotation.T]
    gfxdraw.filled_polygon(surf, points, (230, 120, 30))
    gfxdraw.aapolygon(surf, points, (230, 120, 30))

    return surf
