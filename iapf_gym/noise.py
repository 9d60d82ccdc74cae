"""Imperfect sensing and actuation: lidar range noise, dropout and spurious returns, and a
perturbation of the applied command, all seeded and the same in the single and the vector env.

The models
----------
:class:`SensorNoise` corrupts each lidar scan after it is taken, beam by beam, in this order:

1. ``range_std`` [m]: a beam with a return (a true range below ``max_range``) reads ``r + e``,
   ``e ~ N(0, range_std^2)``, clipped to ``[0, max_range]``. The Hokuyo UTM-30LX of BARN's Jackal
   is simulated with ``sigma = 0.001`` m and TurtleBot3's LDS-01 Gazebo model with 0.01 m;
   IR-SIM's lidar uses 0.2 m when its noise is on.
2. ``dropout``: a beam with a return reads "no return" (``max_range``) with this probability
   (robot-sf drops 0.5% of its beams).
3. ``spurious``: any beam reads a uniform random range in ``[0, r)``, shorter than its truth,
   with this probability (robot-sf corrupts 0.2%: dust, rain, a reflection).

:class:`ActuationNoise` perturbs the command actually applied, in proportion to it, as IR-SIM's
velocity noise (its default ``alpha = [0.03, 0, 0, 0.03]``): for a differential-drive robot
``v' = v + N(0, alpha_v^2 v^2)`` and ``w' = w + N(0, alpha_w^2 w^2)``; for the holonomic robot
each velocity component ``u' = u + N(0, alpha_v^2 |u|^2)``. It changes the dynamics (that is
its purpose); :class:`SensorNoise` never does: with the same actions the robot moves exactly as
without it.

Random numbers
--------------
The numbers come from the env's own seeded generator without drawing from it: at every reset
the env spawns a child of its generator's seed sequence (``np_random.bit_generator.seed_seq``)
and takes a 64-bit episode key from it, so the scenarios drawn by ``np_random`` are the same
with and without noise. Each value is then a counter-based hash (splitmix64) of the episode
key, the step, the beam and the draw: a pure function of integers, computed for all envs of a
vector env in a few array operations (one generator call per env and step would cost more than
the step itself), and the same numbers in env ``i`` of a vector env as in a single env with the
same seed, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

__all__ = ["ACTUATION_PRESETS", "SENSOR_PRESETS", "ActuationNoise", "SensorNoise",
           "apply_actuation_noise", "apply_sensor_noise", "episode_key", "parse_actuation_noise",
           "parse_sensor_noise"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_SHIFT_30, _SHIFT_27, _SHIFT_31 = np.uint64(30), np.uint64(27), np.uint64(31)
_SHIFT_11 = np.uint64(11)
_UNIT = 1.0 / float(1 << 53)  # 53 random bits to a double in [0, 1)
#: draws per beam and step: two for the Gaussian (Box-Muller), dropout, spurious, its range
_SENSOR_DRAWS = 5
#: draws per step of the actuation noise: two Gaussians (Box-Muller pairs)
_ACTUATION_DRAWS = 4
_ACTUATION_STREAM = np.uint64(1 << 62)  # keeps the actuation counters apart from the lidar's


def _probability(value: float, name: str) -> float:
    if not 0.0 <= value < 1.0:
        raise ValueError(f"sensor_noise.{name}: expected a probability in [0, 1), got {value}")
    return value


def _real(value: Any, owner: str, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{owner}.{name}: expected a number, got {type(value).__name__} "
                         f"{value!r}")
    number = float(value)
    if not math.isfinite(number) or number < 0.0:
        raise ValueError(f"{owner}.{name}: expected a finite number >= 0, got {number}")
    return number


@dataclass(frozen=True)
class SensorNoise:
    """Lidar corruption (see the module docstring); every field 0 is exact sensing.

    :param range_std: [m] standard deviation of the Gaussian range error of a return.
    :param dropout: probability that a beam with a return reads "no return".
    :param spurious: probability that a beam reads a uniform random range shorter than its truth.
    """

    range_std: float = 0.0
    dropout: float = 0.0
    spurious: float = 0.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "range_std", _real(self.range_std, "sensor_noise", "range_std"))
        if self.range_std > 100.0:
            raise ValueError(f"sensor_noise.range_std: expected at most 100 m, got "
                             f"{self.range_std}")
        for name in ("dropout", "spurious"):
            set_(self, name, _probability(_real(getattr(self, name), "sensor_noise", name),
                                          name))

    @property
    def active(self) -> bool:
        """Whether any field is non-zero."""
        return bool(self.range_std or self.dropout or self.spurious)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class ActuationNoise:
    """Perturbation of the applied command in proportion to it (see the module docstring).

    :param linear: relative standard deviation of the speed (IR-SIM's ``alpha[0]``).
    :param angular: relative standard deviation of the turn rate (IR-SIM's ``alpha[3]``).
    """

    linear: float = 0.0
    angular: float = 0.0

    def __post_init__(self) -> None:
        for name in ("linear", "angular"):
            value = _real(getattr(self, name), "actuation_noise", name)
            if value > 1.0:
                raise ValueError(f"actuation_noise.{name}: expected at most 1 (100% of the "
                                 f"command), got {value}")
            object.__setattr__(self, name, value)

    @property
    def active(self) -> bool:
        return bool(self.linear or self.angular)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


#: ``"realistic"``: a few cm of range error (between TurtleBot3's 0.01 m and IR-SIM's 0.2 m),
#: 1% dropout (about twice robot-sf's 0.5%), 0.3% spurious returns (robot-sf 0.2%).
#: ``"harsh"``: IR-SIM's 0.2 m, 5% dropout, 2% spurious returns.
SENSOR_PRESETS: dict[str, SensorNoise] = {
    "realistic": SensorNoise(range_std=0.03, dropout=0.01, spurious=0.003),
    "harsh": SensorNoise(range_std=0.2, dropout=0.05, spurious=0.02),
}
#: ``"realistic"``: IR-SIM's default ``alpha = [0.03, 0, 0, 0.03]``; ``"harsh"``: 10%.
ACTUATION_PRESETS: dict[str, ActuationNoise] = {
    "realistic": ActuationNoise(linear=0.03, angular=0.03),
    "harsh": ActuationNoise(linear=0.1, angular=0.1),
}


def _parse(value: Any, kind: type, presets: Mapping[str, Any], name: str) -> Any:
    if value is None:
        return None
    if isinstance(value, kind):
        return value if value.active else None
    if isinstance(value, str):
        if value not in presets:
            raise ValueError(f"{name}: expected None, a preset {sorted(presets)} or a dict of "
                             f"{[f.name for f in fields(kind)]}, got {value!r}")
        return presets[value]
    if isinstance(value, Mapping):
        allowed = {f.name for f in fields(kind)}
        unknown = set(value) - allowed
        if unknown:
            raise ValueError(f"{name}: unknown key(s) {sorted(map(str, unknown))}; allowed: "
                             f"{sorted(allowed)}")
        noise = kind(**value)
        return noise if noise.active else None
    raise ValueError(f"{name}: expected None, a preset {sorted(presets)} or a dict, got "
                     f"{type(value).__name__} {value!r}")


def parse_sensor_noise(value: Any) -> SensorNoise | None:
    """``None``, a preset name, a :class:`SensorNoise` or its dict, checked; ``None`` for exact
    sensing (all fields 0 included)."""
    return _parse(value, SensorNoise, SENSOR_PRESETS, "sensor_noise")


def parse_actuation_noise(value: Any) -> ActuationNoise | None:
    """``None``, a preset name, an :class:`ActuationNoise` or its dict, checked."""
    return _parse(value, ActuationNoise, ACTUATION_PRESETS, "actuation_noise")


def episode_key(rng: np.random.Generator) -> np.uint64:
    """A 64-bit key for one episode's noise, from a child of ``rng``'s seed sequence: ``rng``'s
    own stream is not drawn from (the scenarios stay those of the noise-free env)."""
    sequence = getattr(rng.bit_generator, "seed_seq", None)
    if sequence is None or not hasattr(sequence, "spawn"):
        raise ValueError("noise: expected the env's np_random to be seeded from a "
                         "numpy SeedSequence (as gymnasium seeds it), got a generator without one")
    return np.uint64(sequence.spawn(1)[0].generate_state(1, np.uint64)[0])


def _uniform(keys: np.ndarray, counters: np.ndarray) -> np.ndarray:
    """splitmix64 of ``key + counter * golden`` to doubles in [0, 1); keys (N, 1), counters
    broadcast against them. Pure integer arithmetic: the same bits for any batch shape."""
    with np.errstate(over="ignore"):
        z = keys + (counters + np.uint64(1)) * _GOLDEN
        z = (z ^ (z >> _SHIFT_30)) * _MIX_1
        z = (z ^ (z >> _SHIFT_27)) * _MIX_2
        z = z ^ (z >> _SHIFT_31)
    return (z >> _SHIFT_11).astype(np.float64) * _UNIT


def _gaussian(u1: np.ndarray, u2: np.ndarray) -> np.ndarray:
    """Box-Muller: standard normals from two uniforms in [0, 1)."""
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos((2.0 * math.pi) * u2)


def apply_sensor_noise(ranges: np.ndarray, noise: SensorNoise, keys: np.ndarray,
                       steps: np.ndarray, max_range: float) -> np.ndarray:
    """Noisy ranges (N, n_beams) from true ``ranges`` (N, n_beams) [m], a new array.

    :param keys: (N,) uint64 episode keys (:func:`episode_key`).
    :param steps: (N,) the step each scan belongs to (0 at reset).
    :param max_range: [m] the "no return" reading.
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    n_envs, n_beams = ranges.shape
    keys = np.asarray(keys, dtype=np.uint64).reshape(n_envs, 1)
    base = (np.asarray(steps, dtype=np.uint64).reshape(n_envs, 1) * np.uint64(n_beams)
            + np.arange(n_beams, dtype=np.uint64)[None, :]) * np.uint64(_SENSOR_DRAWS)
    has_return = ranges < max_range
    out = ranges.copy()
    if noise.range_std:
        error = noise.range_std * _gaussian(_uniform(keys, base), _uniform(keys, base + 1))
        out = np.where(has_return, np.clip(ranges + error, 0.0, max_range), out)
    if noise.dropout:
        out = np.where(has_return & (_uniform(keys, base + 2) < noise.dropout), max_range, out)
    if noise.spurious:
        spurious = _uniform(keys, base + 3) < noise.spurious
        out = np.where(spurious, _uniform(keys, base + 4) * ranges, out)
    return out


def apply_actuation_noise(commands: np.ndarray, noise: ActuationNoise, keys: np.ndarray,
                          steps: np.ndarray, diff: bool) -> np.ndarray:
    """Perturbed commands (N, 2), a new array: (v, w) for ``diff``, else (vx, vy).

    :param keys: (N,) uint64 episode keys; :param steps: (N,) the step the command is for.
    """
    commands = np.asarray(commands, dtype=np.float64)
    n_envs = commands.shape[0]
    keys = np.asarray(keys, dtype=np.uint64).reshape(n_envs, 1)
    base = (np.asarray(steps, dtype=np.uint64).reshape(n_envs, 1) * np.uint64(_ACTUATION_DRAWS)
            + np.array([0, 2], dtype=np.uint64)[None, :]) | _ACTUATION_STREAM
    normal = _gaussian(_uniform(keys, base), _uniform(keys, base + 1))  # (N, 2)
    if diff:
        scale = np.array([noise.linear, noise.angular])[None, :] * np.abs(commands)
    else:
        scale = noise.linear * np.abs(commands)
    return commands + scale * normal
