"""Drawing, kept apart from the simulation: a frame is a pure function of the state it is given.

pygame is imported lazily, so the environment works without the ``render`` extra.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from iapf_gym.scenario import Scenario

PIXELS_PER_METRE = 32
COLOURS: dict[str, tuple[int, int, int]] = {
    "background": (250, 250, 247),
    "wall": (40, 40, 40),
    "known": (90, 90, 100),       # static obstacles on the prior map
    "unknown": (230, 130, 30),    # static obstacles missing from the prior map
    "moving": (150, 60, 200),     # moving obstacles
    "goal": (40, 170, 70),
    "start": (60, 110, 220),
    "robot": (30, 80, 200),
    "trajectory": (60, 110, 220),
    "lidar": (235, 90, 90),
    "path": (20, 160, 160),
}


def _import_pygame() -> Any:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    try:
        import pygame
    except ImportError as error:  # pragma: no cover - exercised only without the extra
        raise ImportError("rendering needs pygame: pip install 'iapf-gym[render]'") from error
    return pygame


class Renderer:
    """Draws frames of an episode; ``"human"`` also shows them in a pygame window.

    :param mode: ``"rgb_array"`` or ``"human"``.
    :param fps: frame rate of the ``"human"`` window.
    """

    def __init__(self, mode: str, fps: int = 10) -> None:
        self.mode = mode
        self.fps = fps
        self._pygame = _import_pygame()
        self._window: Any = None
        self._clock: Any = None

    def draw(self, scenario: Scenario, obstacles: np.ndarray, position: np.ndarray,
             lidar_ranges: np.ndarray, lidar_angles: np.ndarray, trajectory: np.ndarray,
             paths: Sequence[np.ndarray] = ()) -> np.ndarray | None:
        """Draw one frame; return it as uint8 (H, W, 3) in ``"rgb_array"`` mode.

        :param obstacles: (M, 3) every obstacle now, static ones first in scenario order, then
            the moving ones (as :meth:`iapf_gym.world.World.obstacles` gives them).
        :param paths: optional polylines (K, 2) to overlay, e.g. a planner's global path.
        """
        pygame = self._pygame
        width = round(scenario.size[0] * PIXELS_PER_METRE)
        height = round(scenario.size[1] * PIXELS_PER_METRE)
        surface = pygame.Surface((width, height))
        surface.fill(COLOURS["background"])

        def pixel(point: Sequence[float]) -> tuple[int, int]:
            return (round(point[0] * PIXELS_PER_METRE),
                    round(height - point[1] * PIXELS_PER_METRE))

        def metres(distance: float) -> int:
            return max(1, round(distance * PIXELS_PER_METRE))

        static = [o for o in scenario.obstacles if not o.moving]
        kinds = ["known" if o.known else "unknown" for o in static]
        kinds += ["moving"] * (len(obstacles) - len(static))
        for (x, y, radius), kind in zip(obstacles, kinds, strict=True):
            pygame.draw.circle(surface, COLOURS[kind], pixel((x, y)), metres(radius))

        goal = scenario.goal
        pygame.draw.circle(surface, COLOURS["goal"], pixel(goal), metres(scenario.goal_tolerance),
                           width=2)
        pygame.draw.circle(surface, COLOURS["goal"], pixel(goal), 4)
        sx, sy = pixel(scenario.start)
        pygame.draw.line(surface, COLOURS["start"], (sx - 5, sy - 5), (sx + 5, sy + 5), 2)
        pygame.draw.line(surface, COLOURS["start"], (sx - 5, sy + 5), (sx + 5, sy - 5), 2)

        for path in paths:
            if len(path) >= 2:
                pygame.draw.lines(surface, COLOURS["path"], False, [pixel(p) for p in path], 2)
        origin = pixel(position)
        for distance, angle in zip(lidar_ranges, lidar_angles, strict=True):
            end = (position[0] + distance * np.cos(angle), position[1] + distance * np.sin(angle))
            pygame.draw.line(surface, COLOURS["lidar"], origin, pixel(end), 1)
        if len(trajectory) >= 2:
            pygame.draw.lines(surface, COLOURS["trajectory"], False,
                              [pixel(p) for p in trajectory], 2)
        pygame.draw.circle(surface, COLOURS["robot"], origin, metres(scenario.robot_radius))
        pygame.draw.rect(surface, COLOURS["wall"], (0, 0, width, height), width=2)

        if self.mode == "human":
            self._show(surface)
            return None
        return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)).copy()

    def _show(self, surface: Any) -> None:
        pygame = self._pygame
        if self._window is None:
            pygame.display.init()
            pygame.display.set_caption("iapf-gym")
            self._window = pygame.display.set_mode(surface.get_size())
            self._clock = pygame.time.Clock()
        if self._window.get_size() != surface.get_size():
            self._window = self._pygame.display.set_mode(surface.get_size())
        pygame.event.pump()
        self._window.blit(surface, (0, 0))
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self) -> None:
        if self._window is not None:
            self._pygame.display.quit()
            self._window = None
