"""IAPF's safety filter as a shield for any local planner's command.

The filter of :mod:`agents.planners.iapf` (its docstring, step 3: for every wall, known circle
and unexplained lidar return within ``range`` the command must satisfy ``v . n <= u + (rho -
clearance) / time``, a discrete control barrier function, ``u`` the approach speed of a tracked
mover) does not depend on the potential field that produced the command. :class:`SafetyShield`
packages it, with its own :class:`agents.planners.tracking.ObjectTracker`, so that another
local planner (``ppo-guided --shield``, :mod:`agents.rl.guided`) can run under exactly the
filter IAPF runs under: shielding in the sense of safe RL (Alshiekh et al. 2018, "Safe
Reinforcement Learning via Shielding"), here with the control barrier function of IAPF.

The shield sees what IAPF sees: the episode's public ``info`` (walls, known obstacles, the
robot's radius and speed) and, each step, the position, the ranges and the global layer's
classification of the returns (:class:`agents.planners.global_layer.GlobalStep`).

Differential drive: :meth:`SafetyShield.apply_drive` works in ``(v, w)``. A command cannot move
the robot along any velocity it likes, so the filter checks the path it will drive instead:
the command held for one control step and then braking at both acceleration limits
(:func:`agents.planners.unicycle.arc_guard`) against the scan's returns, the known circles and
the walls; where that path comes within ``clearance`` of something, it brakes, or brakes and
turns, within the dynamic window instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.planners.global_layer import GlobalStep
from agents.planners.iapf import (
    IAPFParams,
    PredictionParams,
    filter_command,
    guard_drive,
    predicted_movers,
)
from agents.planners.policy import EpisodeInfo, Perception
from agents.planners.tracking import ObjectTracker
from agents.planners.unicycle import DriveCommand

__all__ = ["SafetyShield", "ShieldParams"]

_IAPF = IAPFParams()


@dataclass(frozen=True)
class ShieldParams:
    """The filter's parameters; IAPF's by default (:class:`agents.planners.iapf.IAPFParams`).

    :param clearance: the clearance the filter converges to [m].
    :param time: its time constant [s].
    :param range: obstacles within this clearance enter the filter [m].
    :param prediction: the predictive step on the tracked movers (IAPF's), used when
        :meth:`SafetyShield.apply` is given the confirmed cells; ``None``: reactive only.
    """

    clearance: float = _IAPF.safety_clearance
    time: float = _IAPF.safety_time
    range: float = _IAPF.safety_range
    prediction: PredictionParams | None = _IAPF.prediction

    def __post_init__(self) -> None:
        if self.prediction is not None and not isinstance(self.prediction, PredictionParams):
            raise ValueError(f"shield prediction: expected PredictionParams or None, got "
                             f"{self.prediction!r}")
        for name, low in (("clearance", 0.0), ("time", None), ("range", None)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and (value >= low if low is not None else value > 0)):
                bound = ">= 0" if low is not None else "> 0"
                raise ValueError(f"shield {name}: expected a finite number {bound}, got "
                                 f"{value!r}")


class SafetyShield:
    """IAPF's safety filter on a velocity command, with the tracker it needs.

    ``reset(episode)`` at each episode's start; then, once per control step and in order,
    ``apply(position, command, step, ranges)``.

    :param params: the filter's parameters.
    """

    def __init__(self, params: ShieldParams | None = None) -> None:
        self.params = params or ShieldParams()
        self.episode: EpisodeInfo | None = None
        self.tracker: ObjectTracker | None = None

    def reset(self, episode: EpisodeInfo) -> None:
        """Start an episode (the tracker forgets every object)."""
        self.episode = episode
        self.tracker = ObjectTracker.for_lidar(episode.dt, episode.range_std)

    def apply(self, position: np.ndarray, command: np.ndarray, step: GlobalStep,
              ranges: np.ndarray, confirmed: np.ndarray | None = None) -> np.ndarray:
        """The filtered velocity [m/s] nearest to ``command`` [m/s].

        :param step: this control step's output of the global layer (its hit points and
            which returns the known map does not explain).
        :param confirmed: (n,) per beam, whether its hit point is on a cell the lidar mapper
            has confirmed (``mapper.confirmed(mapper.grid.spec.flat_of_points(step.points))``
            of the layer's :class:`agents.planners.mapping.LidarMapper`): with it the filter
            also avoids the tracked movers' predicted positions as IAPF's does
            (:func:`agents.planners.iapf.avoid_predicted`); without it, it is reactive only.
        :raises RuntimeError: before the first :meth:`reset`.
        """
        if self.episode is None or self.tracker is None:
            raise RuntimeError("apply: expected reset(episode) first, got no episode")
        objects = self.tracker.update(position, step.points, ranges, step.unexplained)
        p = self.params
        movers = None
        if confirmed is not None and p.prediction is not None:
            movers = predicted_movers(objects, confirmed, _IAPF.mover_speed,
                                      _IAPF.predicted_mover_speed)
        return filter_command(self.episode, self.episode.known_obstacles, position,
                              np.asarray(command, dtype=np.float64), step.points,
                              step.unexplained, objects, p.clearance, p.time, p.range,
                              movers, p.prediction)

    def apply_drive(self, perception: Perception, command: DriveCommand, step: GlobalStep
                    ) -> DriveCommand:
        """Diff drive: the admissible ``(v, w)`` nearest to ``command`` (module docstring).

        :raises RuntimeError: before the first :meth:`reset`, or for a holonomic episode.
        """
        if self.episode is None:
            raise RuntimeError("apply_drive: expected reset(episode) first, got no episode")
        return guard_drive(self.episode, perception, command, step.points, step.unexplained,
                           self.params.clearance, _IAPF.guard_obstacle_speed)
