"""The robot's kinematics: the holonomic disk, or a differential-drive robot with limits.

Two robots share the world (see ``docs/kinematics.md``):

- ``"holonomic"`` (the default): the action is a velocity (vx, vy) in units of ``max_speed``;
  the velocity follows it after the world's actuation delay. An optional acceleration limit
  ``max_accel`` [m/s^2] bounds the change of the commanded velocity per control step (off by
  default, and then every number is as before, bit for bit).
- ``"diff"``: a differential-drive (unicycle) robot. Its heading is state (the pymunk body's
  angle), its velocity is always ``v * (cos heading, sin heading)``, and the action (a_v, a_w)
  in [-1, 1]^2 is a command in units of the :class:`DriveLimits`, clipped and then
  rate-limited per control step by the acceleration limits.

The command mapping and the rate limits are pure functions of floats or of arrays over envs
(the same IEEE operations either way, as in :mod:`iapf_gym.episode`), so that the single env
and the vector env compute the same numbers bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

HOLONOMIC, DIFF = "holonomic", "diff"
KINEMATICS = (HOLONOMIC, DIFF)


def check_kinematics(value: Any, name: str = "kinematics") -> str:
    """``value`` if it names a robot (``"holonomic"`` or ``"diff"``), else ``ValueError``."""
    if not isinstance(value, str) or value not in KINEMATICS:
        raise ValueError(f"{name}: expected one of {list(KINEMATICS)}, got {value!r}")
    return value


def _positive(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: expected a positive finite number, got "
                         f"{type(value).__name__} {value!r}")
    number = float(value)
    if not (math.isfinite(number) and number > 0.0):
        raise ValueError(f"{name}: expected a positive finite number, got {number!r}")
    return number


@dataclass(frozen=True)
class DriveLimits:
    """The differential-drive robot's limits, SI units.

    The defaults follow the robots navigation benchmarks use: JaxMARL's JaxNav drives at most
    1 m/s and 0.6 rad/s with 1 m/s^2 and 1 rad/s^2; BARN's Clearpath Jackal reaches 2 m/s and
    4 rad/s. The forward speed is JaxNav's 1 m/s, which is also the holonomic robot's
    ``max_speed``, so the two robots' step limits and suites match. The turn rate, 1.5 rad/s,
    lies between JaxNav (0.6, which needs 5 s to turn around and makes a U-trap a long detour)
    and the Jackal (4). The linear acceleration is JaxNav's 1 m/s^2 (1 s from rest to top
    speed); the angular one, 3 rad/s^2, reaches the top turn rate in 0.5 s (JaxNav's 1 rad/s^2
    at 0.6 rad/s also takes 0.6 s). Reversing is allowed but slow, 0.3 m/s, enough to back out
    of a dead end (JaxNav has no reverse, a TurtleBot's is symmetric).

    :param max_forward_speed: top forward speed [m/s]; the env's ``max_speed``.
    :param max_reverse_speed: top reverse speed [m/s], at most ``max_forward_speed``.
    :param max_turn_rate: top turn rate |w| [rad/s].
    :param max_linear_accel: |dv/dt| limit [m/s^2], applied per control step.
    :param max_angular_accel: |dw/dt| limit [rad/s^2], applied per control step.
    """

    max_forward_speed: float = 1.0  # [m/s]
    max_reverse_speed: float = 0.3  # [m/s]
    max_turn_rate: float = 1.5  # [rad/s]
    max_linear_accel: float = 1.0  # [m/s^2]
    max_angular_accel: float = 3.0  # [rad/s^2]

    def __post_init__(self) -> None:
        for item in fields(self):
            object.__setattr__(self, item.name, _positive(getattr(self, item.name),
                                                          f"drive_limits.{item.name}"))
        if self.max_reverse_speed > self.max_forward_speed:
            raise ValueError(f"drive_limits.max_reverse_speed: expected at most "
                             f"max_forward_speed={self.max_forward_speed}, got "
                             f"{self.max_reverse_speed}")

    def to_dict(self) -> dict[str, float]:
        """The five limits by name (floats)."""
        return asdict(self)

    @classmethod
    def parse(cls, value: DriveLimits | Mapping[str, Any] | None) -> DriveLimits:
        """A DriveLimits from itself, a dict of some of its fields, or None (the defaults);
        an unknown key or a bad value is a ``ValueError`` naming it."""
        if value is None:
            return cls()
        if isinstance(value, DriveLimits):
            return value
        if not isinstance(value, Mapping):
            raise ValueError(f"drive_limits: expected DriveLimits, a dict or None, got "
                             f"{type(value).__name__}")
        names = {item.name for item in fields(cls)}
        unknown = set(value) - names
        if unknown:
            raise ValueError(f"drive_limits: unknown key(s) {sorted(map(str, unknown))}; "
                             f"allowed: {sorted(names)}")
        return cls(**value)


def parse_max_accel(value: Any) -> float | None:
    """The holonomic robot's ``max_accel`` [m/s^2]: None (off) or a positive finite number."""
    return None if value is None else _positive(value, "max_accel")


# -- scalar-or-array arithmetic: the same IEEE operations either way ------------------------
def _clip(value: Any, low: Any, high: Any) -> Any:
    if isinstance(value, np.ndarray):
        return np.minimum(np.maximum(value, low), high)
    return min(high, max(low, value))


def diff_command(a_v: Any, a_w: Any, limits: DriveLimits) -> tuple[Any, Any]:
    """Map finite action components to the commanded (v [m/s], w [rad/s]): clip each to
    [-1, 1], then ``v = a_v * max_forward_speed`` (``a_v * max_reverse_speed`` below 0) and
    ``w = a_w * max_turn_rate``. Floats, or arrays over envs."""
    a_v = _clip(a_v, -1.0, 1.0)
    a_w = _clip(a_w, -1.0, 1.0)
    if isinstance(a_v, np.ndarray):
        v = np.where(a_v >= 0.0, a_v * limits.max_forward_speed, a_v * limits.max_reverse_speed)
    else:
        v = a_v * (limits.max_forward_speed if a_v >= 0.0 else limits.max_reverse_speed)
    return v, a_w * limits.max_turn_rate


def rate_limit(value: Any, previous: Any, max_change: float) -> Any:
    """``value`` moved at most ``max_change`` from ``previous``:
    ``clip(value, previous - max_change, previous + max_change)``."""
    return _clip(value, previous - max_change, previous + max_change)


def diff_applied(a_v: Any, a_w: Any, previous_v: Any, previous_w: Any, limits: DriveLimits,
                 dt: float) -> tuple[Any, Any]:
    """The (v, w) the diff robot applies this control step: :func:`diff_command`, then
    :func:`rate_limit` from the previous step's applied (v, w) by ``accel * dt``."""
    v, w = diff_command(a_v, a_w, limits)
    return (rate_limit(v, previous_v, limits.max_linear_accel * dt),
            rate_limit(w, previous_w, limits.max_angular_accel * dt))


def accel_limit(x: Any, y: Any, previous_x: Any, previous_y: Any, max_change: float
                ) -> tuple[Any, Any]:
    """The holonomic ``max_accel``: the commanded velocity (x, y) moved at most ``max_change``
    [m/s] (Euclidean) from the previous one, along the straight line between them."""
    change_x = x - previous_x
    change_y = y - previous_y
    if isinstance(change_x, np.ndarray):
        size = np.sqrt(change_x * change_x + change_y * change_y)
        over = size > max_change
        scale = max_change / np.maximum(size, max_change)
        return (np.where(over, previous_x + change_x * scale, x),
                np.where(over, previous_y + change_y * scale, y))
    size = math.sqrt(change_x * change_x + change_y * change_y)
    if size > max_change:
        scale = max_change / size
        return previous_x + change_x * scale, previous_y + change_y * scale
    return x, y


def wrap_angle(angle: Any) -> Any:
    """``angle`` [rad] wrapped to [-pi, pi) (floats, or arrays: ``%`` rounds alike)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def start_heading(start: tuple[float, float], goal: tuple[float, float],
                  heading: float | None) -> float:
    """The diff robot's initial heading [rad]: the scenario's, else toward the goal."""
    if heading is not None:
        return float(heading)
    return math.atan2(goal[1] - start[1], goal[0] - start[0])


def cos_sin(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``math.cos`` and ``math.sin`` of every angle (the libm values pymunk and the single env
    use; numpy's vectorised cos and sin may differ from them in the last bit)."""
    values = angles.tolist()
    return (np.fromiter(map(math.cos, values), np.float64, len(values)),
            np.fromiter(map(math.sin, values), np.float64, len(values)))
