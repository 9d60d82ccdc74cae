"""A scan filter in front of every scripted planner: one bad beam must not fool them.

The env's lidar may be noisy (``sensor_noise``, :mod:`iapf_gym.noise`): a Gaussian range error
of ``range_std``, a *dropout* (a beam with a return reads "no return") and a *spurious* return
(a beam reads a uniform random range shorter than its truth: a ghost obstacle for one scan).
The planners read the sensor model only from the reset ``info["sensor_noise"]``
(:meth:`SensorModel.from_info`), never from the simulator, and run every scan through
:class:`ScanFilter` before anything else sees it (:class:`agents.planners.policy.
ScriptedPolicy`), so IAPF's mapping, global layer and safety filter, DWA, APF-RW and the
others all get the same cleaned scan.

What the filter does, beam by beam, each scan
---------------------------------------------
1. *Confirm.* A return counts only when something else saw it: a neighbouring beam of the
   same scan returned within ``confirm_distance`` (+ ``noise_sigmas`` ``range_std``, and at
   least ``neighbour_share`` of the gap between two beams at that range) of its hit point, or
   the same or a neighbouring beam of the previous scan did (raw or as filtered) within that
   distance. Points are compared in the world frame, so the robot's own motion does not
   matter; a mover at 2 m/s moves 0.2 m between scans and is still confirmed. A spurious
   range is uniform over ``[0, r)``, so it lands within a few decimetres of another return
   only rarely (and then it is next to a real surface anyway); a real obstacle first seen by
   one beam is confirmed one scan (0.1 s) later.
2. *Hold.* A beam that reads "no return", or whose return is not confirmed, keeps the
   previous scan's filtered return for at most ``hold_steps`` scans: its world point,
   re-measured from where the robot now is along this scan's beam (a dropout on an obstacle
   must not open a way through it). ``hold_steps`` grows with the dropout probability
   ``p`` so that a run of dropouts longer than the hold has probability at most
   ``hold_miss``: ``ceil(log(hold_miss) / log(p))``, between ``min_hold_steps`` and
   ``max_hold_steps``.
3. *Margin.* Every kept return is pulled in by ``margin_sigmas`` ``range_std``: a return that
   reads long by that much still leaves the planners' margins.

Before all three, a return is *impossible* when it lies inside the robot's own disk by more
than the noise explains (a range under ``robot_radius - noise_sigmas range_std``): while the
episode runs no surface is there, since touching one ends it. Such a return is never
confirmed, however close the real surface beside it (a spurious return next to a near wall
lands within the confirmation distance of the wall's own returns; measured: one on Trap made
IAPF's safety filter swerve from a ghost 0.04 m away into a known obstacle); the beam holds
its last return instead, as for a dropout.

Beside the filter, the band round the known map within which a return is explained by it
(:class:`agents.planners.mapping.LidarMapper`, APF's unexplained returns) widens by
``EXPLAINED_SIGMAS`` ``range_std`` (the margin's share): a wall pulled in by the margin is
still the wall, not an unknown obstacle in front of it for DWA to grow and IAPF to repel from
harder; wider, it hides unknown obstacles next to known ones.

With exact sensing (``info["sensor_noise"]`` ``None`` or all zero) there is no filter: the
policies' actions are what they were bit for bit (tested by hashing action sequences).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["EXPLAINED_SIGMAS", "ScanFilter", "ScanFilterParams", "SensorModel"]

#: a noisy lidar widens the band round the known map within which a return is explained (the
#: lidar mapper's, APF's) by this many ``range_std``: the filter's margin, so a known surface
#: pulled in by it is still the known surface. Not 3 more for the range error: at 4 the band
#: (0.8 m at range_std 0.2 m) hid unknown obstacles next to known ones, and IAPF hit them (12
#: Unknown tuning seeds at range_std 0.1 m: 4 collisions at 4, none at 0 or 1)
EXPLAINED_SIGMAS = 1.0
_NO_RETURN = 1.0 - 1e-6  # a range at or above this share of the maximum is no return


@dataclass(frozen=True)
class SensorModel:
    """What the planners know of the lidar's noise (``info["sensor_noise"]``).

    :param range_std: [m] standard deviation of a return's range error.
    :param dropout: probability that a beam with a return reads "no return".
    :param spurious: probability that a beam reads a random shorter range.
    """

    range_std: float = 0.0
    dropout: float = 0.0
    spurious: float = 0.0

    def __post_init__(self) -> None:
        for name in ("range_std", "dropout", "spurious"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ValueError(f"sensor model {name}: expected a finite number >= 0, got "
                                 f"{value!r}")
        for name in ("dropout", "spurious"):
            if getattr(self, name) >= 1.0:
                raise ValueError(f"sensor model {name}: expected a probability below 1, got "
                                 f"{getattr(self, name)!r}")

    @property
    def active(self) -> bool:
        """Whether the sensor is noisy at all."""
        return bool(self.range_std or self.dropout or self.spurious)

    @classmethod
    def from_info(cls, info: Mapping[str, Any]) -> SensorModel | None:
        """The model named by a reset ``info`` (``info["sensor_noise"]``, a dict of the fields
        or ``None``); ``None`` for exact sensing (missing, ``None`` or every field zero).
        Fields the planners do not use (``angle_std``) are ignored.

        :raises ValueError: for a value that is neither ``None`` nor a mapping, or a bad field.
        """
        value = info.get("sensor_noise")
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise ValueError(f"info['sensor_noise']: expected None or a dict of range_std, "
                             f"dropout and spurious, got {type(value).__name__} {value!r}")
        model = cls(**{name: float(value.get(name, 0.0))
                       for name in ("range_std", "dropout", "spurious")})
        return model if model.active else None


@dataclass(frozen=True)
class ScanFilterParams:
    """Parameters of :class:`ScanFilter` (units in brackets; see the module docstring).

    :param confirm_distance: [m] a return is confirmed by another within this (plus the
        noise's share below).
    :param neighbour_share: ... or within this share of the gap between two neighbouring beams
        at the return's range (a surface seen from afar is sampled that sparsely).
    :param noise_sigmas: the confirmation distance grows by this many ``range_std``.
    :param hold_miss: a run of dropouts longer than the hold has at most this probability.
    :param min_hold_steps: the fewest scans a return is held for.
    :param max_hold_steps: the most scans a return is held for.
    :param margin_sigmas: kept returns are pulled in by this many ``range_std``.
    """

    confirm_distance: float = 0.25  # [m]
    neighbour_share: float = 1.2
    noise_sigmas: float = 3.0
    hold_miss: float = 1e-3
    min_hold_steps: int = 2
    max_hold_steps: int = 6
    margin_sigmas: float = 1.0

    def __post_init__(self) -> None:
        for name in ("confirm_distance", "neighbour_share", "noise_sigmas", "margin_sigmas"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ValueError(f"scan filter {name}: expected a finite number >= 0, got "
                                 f"{value!r}")
        if not 0.0 < self.hold_miss < 1.0:
            raise ValueError(f"scan filter hold_miss: expected a probability in (0, 1), got "
                             f"{self.hold_miss!r}")
        for name in ("min_hold_steps", "max_hold_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"scan filter {name}: expected an integer >= 0, got "
                                 f"{value!r}")
        if self.max_hold_steps < self.min_hold_steps:
            raise ValueError(f"scan filter max_hold_steps: expected at least min_hold_steps "
                             f"({self.min_hold_steps}), got {self.max_hold_steps}")


class ScanFilter:
    """Confirm, hold and margin (module docstring) for one episode's scans.

    ``reset()`` at each episode's start, then :meth:`filter` once per scan, in order.

    :param model: the sensor model (:meth:`SensorModel.from_info`).
    :param max_range: the lidar's maximum range [m] (a range at it is no return).
    :param beam_spacing: angle between two neighbouring beams [rad].
    :param params: the filter's parameters.
    :param robot_radius: [m] the robot's radius: a return inside its disk by more than the
        noise explains is impossible (module docstring); 0 checks nothing.
    """

    def __init__(self, model: SensorModel, max_range: float, beam_spacing: float,
                 params: ScanFilterParams | None = None, robot_radius: float = 0.0) -> None:
        if not (math.isfinite(max_range) and max_range > 0.0):
            raise ValueError(f"max_range: expected a positive distance [m], got {max_range!r}")
        if not (math.isfinite(beam_spacing) and beam_spacing > 0.0):
            raise ValueError(f"beam_spacing: expected a positive angle [rad], got "
                             f"{beam_spacing!r}")
        self.model = model
        self.params = params or ScanFilterParams()
        self.max_range = float(max_range)
        self.beam_spacing = float(beam_spacing)
        p = self.params
        self.distance = p.confirm_distance + p.noise_sigmas * model.range_std
        self.margin = p.margin_sigmas * model.range_std
        if not (math.isfinite(robot_radius) and robot_radius >= 0.0):
            raise ValueError(f"robot_radius: expected a distance >= 0 [m], got {robot_radius!r}")
        #: returns shorter than this are impossible while the episode runs
        self.min_range = max(0.0, robot_radius - p.noise_sigmas * model.range_std)
        if model.dropout > 0.0:
            steps = math.ceil(math.log(p.hold_miss) / math.log(model.dropout))
        else:
            steps = p.min_hold_steps
        self.hold_steps = min(p.max_hold_steps, max(p.min_hold_steps, steps))
        self._raw: np.ndarray | None = None  # previous scan's raw hit points (nan: none)
        self._kept: np.ndarray | None = None  # previous scan's filtered hit points (nan: none)
        self._age = np.empty(0, dtype=np.intp)
        #: this scan's beams whose return was not confirmed (dropped or held)
        self.rejected = np.empty(0, dtype=bool)
        #: this scan's beams that kept an earlier return (a dropout or an unconfirmed return)
        self.held = np.empty(0, dtype=bool)

    def reset(self) -> None:
        """Forget the previous scans (a new episode)."""
        self._raw = None
        self._kept = None
        self._age = np.empty(0, dtype=np.intp)
        self.rejected = np.empty(0, dtype=bool)
        self.held = np.empty(0, dtype=bool)

    def filter(self, position: np.ndarray, ranges: np.ndarray, directions: np.ndarray
               ) -> np.ndarray:
        """The filtered ranges [m] of one scan (a new array; ``max_range`` for no return).

        :param position: the robot's centre [m].
        :param ranges: (n,) the scan's ranges [m].
        :param directions: (n, 2) this scan's world-frame unit beam directions.
        """
        ranges = np.asarray(ranges, dtype=np.float64)
        count = len(ranges)
        hit = ranges < self.max_range * _NO_RETURN
        points = position[None, :] + ranges[:, None] * directions
        raw = np.where(hit[:, None], points, np.nan)
        # a return's confirmation distance: fixed, or the beams' spacing at that range
        reach = np.maximum(self.distance, self.params.neighbour_share * self.beam_spacing
                           * ranges + self.params.noise_sigmas * self.model.range_std)
        confirmed = np.zeros(count, dtype=bool)
        if count > 1:
            for shift in (1, -1):
                confirmed |= _near(raw, np.roll(raw, shift, axis=0), reach)
        if self._raw is not None and self._kept is not None and len(self._raw) == count:
            for previous in (self._raw, self._kept):
                for shift in (0, 1, -1):
                    confirmed |= _near(raw, np.roll(previous, shift, axis=0), reach)
        confirmed &= hit & (ranges >= self.min_range)
        out = np.full(count, self.max_range)
        out[confirmed] = np.maximum(ranges[confirmed] - self.margin, 0.0)
        kept = np.where(confirmed[:, None], points, np.nan)
        age = np.zeros(count, dtype=np.intp)
        held = np.zeros(count, dtype=bool)
        if self._kept is not None and len(self._kept) == count:
            # a beam without a confirmed return keeps its last one for a few scans
            candidates = ~confirmed & ~np.isnan(self._kept[:, 0]) & (self._age < self.hold_steps)
            if candidates.any():
                offset = self._kept[candidates] - position[None, :]
                along = np.einsum("ij,ij->i", offset, directions[candidates])
                distance = np.hypot(offset[:, 0], offset[:, 1])
                # the held point must still lie ahead of the robot along the beam
                ok = (along > 0.0) & (distance < self.max_range * _NO_RETURN)
                index = np.flatnonzero(candidates)[ok]
                out[index] = np.maximum(distance[ok] - self.margin, 0.0)
                kept[index] = self._kept[index]
                age[index] = self._age[index] + 1
                held[index] = True
        self.rejected = hit & ~confirmed
        self.held = held
        self._raw = raw
        self._kept = kept
        self._age = age
        return out


def _near(points: np.ndarray, others: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Whether each point (n, 2) lies within ``reach`` (n,) of the matching other point (nan:
    none, never near)."""
    dx = points[:, 0] - others[:, 0]
    dy = points[:, 1] - others[:, 1]
    with np.errstate(invalid="ignore"):
        return dx * dx + dy * dy <= reach * reach
