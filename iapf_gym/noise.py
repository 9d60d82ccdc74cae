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
with and without noise. Each beam's randomness at each step is then one 64-bit counter-based
hash (splitmix64) of the episode key, the step and the beam, cut into four 16-bit fields: the
Gaussian error (its low 12 bits index a table of the 4,096 standard-normal quantiles
``ndtri((i + 0.5) / 4096)``, rescaled to unit variance: a normal truncated at 3.4 sigma; 32 KB,
which stays in the cache, where a 65,536-entry table missed it on most beams and cost four times
as much), the dropout and spurious draws (uniform on multiples of 1/65,536, so probabilities
count in those steps) and the spurious range. Pure integer arithmetic and a table look-up: the
same bits for env ``i`` of a vector env as for a single env with the same seed, whatever the
batch. A numba loop does it in one pass when numba is installed, numpy otherwise, both the
same bits (tested); a generator call per env and step would cost more than the step. Measured
(``iapf-nav bench env --noise``, ``docs/noise.md``): the "realistic" preset adds about 10% to a
64-env vector step.
"""

from __future__ import annotations

import functools
import importlib.util
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from scipy.special import ndtri

__all__ = ["ACTUATION_PRESETS", "OFF", "SENSOR_PRESETS", "ActuationNoise", "SensorNoise",
           "apply_actuation_noise", "apply_sensor_noise", "episode_key", "parse_actuation_noise",
           "parse_sensor_noise"]

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MIX_1 = np.uint64(0xBF58476D1CE4E5B9)
_MIX_2 = np.uint64(0x94D049BB133111EB)
_SHIFT_16, _SHIFT_27, _SHIFT_30, _SHIFT_31, _SHIFT_32, _SHIFT_48 = (
    np.uint64(16), np.uint64(27), np.uint64(30), np.uint64(31), np.uint64(32), np.uint64(48))
_FIELD = np.uint64(0xFFFF)  # one 16-bit field of a hash
_LEVELS = 1 << 16
_NORMAL_LEVELS = 1 << 12  # the Gaussian's table: 12 bits of the first field
_NORMAL_FIELD = np.uint64(_NORMAL_LEVELS - 1)
#: the standard-normal quantiles at (i + 0.5) / 4096, rescaled to unit variance
_NORMAL_TABLE = ndtri((np.arange(_NORMAL_LEVELS) + 0.5) / _NORMAL_LEVELS)
_NORMAL_TABLE /= np.sqrt(np.mean(_NORMAL_TABLE * _NORMAL_TABLE))
_ACTUATION_STREAM = np.uint64(1 << 63)  # keeps the actuation counters apart from the lidar's
#: the name of exact sensing / actuation: as ``None``, but given, so it overrides a scenario's key
OFF = "none"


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
        if value == OFF:
            return None
        if value not in presets:
            raise ValueError(f"{name}: expected None, {OFF!r}, a preset {sorted(presets)} or a "
                             f"dict of {[f.name for f in fields(kind)]}, got {value!r}")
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
    """``None``, ``"none"``, a preset name, a :class:`SensorNoise` or its dict, checked;
    ``None`` for exact sensing (``"none"`` and all fields 0 included)."""
    return _parse(value, SensorNoise, SENSOR_PRESETS, "sensor_noise")


def parse_actuation_noise(value: Any) -> ActuationNoise | None:
    """``None``, ``"none"``, a preset name, an :class:`ActuationNoise` or its dict, checked;
    ``None`` for an exact command."""
    return _parse(value, ActuationNoise, ACTUATION_PRESETS, "actuation_noise")


def episode_key(rng: np.random.Generator) -> np.uint64:
    """A 64-bit key for one episode's noise, from a child of ``rng``'s seed sequence: ``rng``'s
    own stream is not drawn from (the scenarios stay those of the noise-free env)."""
    sequence = getattr(rng.bit_generator, "seed_seq", None)
    if sequence is None or not hasattr(sequence, "spawn"):
        raise ValueError("noise: expected the env's np_random to be seeded from a "
                         "numpy SeedSequence (as gymnasium seeds it), got a generator without one")
    return np.uint64(sequence.spawn(1)[0].generate_state(1, np.uint64)[0])


def _hash(keys: np.ndarray, counters: np.ndarray) -> np.ndarray:
    """splitmix64 of ``key + (counter + 1) * golden``; keys (N, 1) broadcast against counters.
    Integer arithmetic only (wrapping), so the bits do not depend on the batch."""
    with np.errstate(over="ignore"):
        z = keys + (counters + np.uint64(1)) * _GOLDEN
        z ^= z >> _SHIFT_30
        z *= _MIX_1
        z ^= z >> _SHIFT_27
        z *= _MIX_2
        z ^= z >> _SHIFT_31
    return z


def _threshold(probability: float) -> np.uint64:
    """A 16-bit field is below this with ``probability`` (rounded to a multiple of 1/65536)."""
    return np.uint64(round(probability * _LEVELS))


def _fraction(field: np.ndarray) -> np.ndarray:
    """A 16-bit field to a double in (0, 1)."""
    return (field.astype(np.float64) + 0.5) * (1.0 / _LEVELS)


NOISE_BACKENDS = ("auto", "numpy", "numba")


@functools.cache
def _numba_available() -> bool:
    return importlib.util.find_spec("numba") is not None


def _use_numba(backend: str) -> bool:
    if backend not in NOISE_BACKENDS:
        raise ValueError(f"backend: expected one of {list(NOISE_BACKENDS)}, got {backend!r}")
    if backend == "numpy":
        return False
    available = _numba_available()
    if backend == "numba" and not available:
        raise ImportError("backend 'numba': numba is not installed; install it with: "
                          "pip install 'iapf-gym[fast]'", name="numba")
    return available


def apply_sensor_noise(ranges: np.ndarray, noise: SensorNoise, keys: np.ndarray,
                       steps: np.ndarray, max_range: float, backend: str = "auto",
                       out: np.ndarray | None = None) -> np.ndarray:
    """Noisy ranges (N, n_beams) from true ``ranges`` (N, n_beams) [m], a new array.

    :param keys: (N,) uint64 episode keys (:func:`episode_key`).
    :param steps: (N,) the step each scan belongs to (0 at reset).
    :param max_range: [m] the "no return" reading (a true range of ``max_range`` or more is
        no return).
    :param backend: ``"numpy"``, ``"numba"`` (a compiled loop: one pass, no temporaries) or
        ``"auto"`` (numba when installed); both give the same bits (tested).
    :param out: a float64 C-contiguous (N, n_beams) array to write into (not ``ranges``), or
        None for a new one.
    """
    ranges = np.asarray(ranges, dtype=np.float64)
    n_envs, n_beams = ranges.shape
    if out is not None and (out.shape != ranges.shape or out.dtype != np.float64
                            or not out.flags.c_contiguous or np.may_share_memory(out, ranges)):
        raise ValueError(f"out: expected a float64 C-contiguous array of shape {ranges.shape} "
                         f"apart from ranges, got {out.dtype} {out.shape}")
    if _use_numba(backend):
        out = np.empty_like(ranges) if out is None else out
        _sensor_kernel()(ranges, _contiguous(keys, np.uint64), _contiguous(steps, np.int64),
                         *_sensor_plan(noise), float(max_range), out)
        return out
    counters = (np.asarray(steps, dtype=np.uint64).reshape(n_envs, 1) * np.uint64(n_beams)
                + np.arange(n_beams, dtype=np.uint64)[None, :])
    z = _hash(np.asarray(keys, dtype=np.uint64).reshape(n_envs, 1), counters)
    no_return = ranges >= max_range
    out = np.empty_like(ranges) if out is None else out
    if noise.range_std:
        np.add(ranges, _scaled_table(noise.range_std)[(z & _NORMAL_FIELD).astype(np.intp)],
               out=out)
        np.clip(out, 0.0, max_range, out=out)
    else:
        np.copyto(out, ranges)
    if noise.dropout:
        no_return |= ((z >> _SHIFT_16) & _FIELD) < _threshold(noise.dropout)
    np.copyto(out, max_range, where=no_return)
    if noise.spurious:
        spurious = ((z >> _SHIFT_32) & _FIELD) < _threshold(noise.spurious)
        if spurious.any():
            out[spurious] = _fraction(z[spurious] >> _SHIFT_48) * np.minimum(
                ranges[spurious], max_range)
    return out


def _contiguous(array: Any, dtype: type) -> np.ndarray:
    """``array`` as a C-contiguous array of ``dtype``, copied only when it is not one (the
    kernels' arguments; a step's few microseconds count at 64 envs)."""
    if isinstance(array, np.ndarray) and array.dtype == dtype and array.flags.c_contiguous:
        return array
    return np.ascontiguousarray(array, dtype=dtype)


@functools.lru_cache(maxsize=64)
def _sensor_plan(noise: SensorNoise) -> tuple[np.ndarray, bool, np.uint64, np.uint64]:
    """The sensor kernel's per-model arguments: the scaled table, whether to use it, the
    dropout and spurious thresholds."""
    table = _scaled_table(noise.range_std) if noise.range_std else _NORMAL_TABLE
    return (table, bool(noise.range_std), _threshold(noise.dropout),
            _threshold(noise.spurious))


_SCALED: dict[float, np.ndarray] = {}


def _scaled_table(std: float) -> np.ndarray:
    """The normal table times ``std`` (cached: one multiply per configuration, not per scan)."""
    table = _SCALED.get(std)
    if table is None:
        if len(_SCALED) > 64:
            _SCALED.clear()
        table = _SCALED[std] = _NORMAL_TABLE * std
    return table


def apply_actuation_noise(commands: np.ndarray, noise: ActuationNoise, keys: np.ndarray,
                          steps: np.ndarray, diff: bool, backend: str = "auto") -> np.ndarray:
    """Perturbed commands (N, 2), a new array: (v, w) for ``diff``, else (vx, vy).

    :param keys: (N,) uint64 episode keys; :param steps: (N,) the step the command is for.
    :param backend: as :func:`apply_sensor_noise`'s.
    """
    commands = np.asarray(commands, dtype=np.float64)
    n_envs = commands.shape[0]
    if _use_numba(backend):
        out = np.empty((n_envs, 2))
        _actuation_kernel()(_contiguous(commands, np.float64), _contiguous(keys, np.uint64),
                            _contiguous(steps, np.int64), _NORMAL_TABLE,
                            noise.linear, noise.angular if diff else noise.linear, out)
        return out
    counters = (np.asarray(steps, dtype=np.uint64).reshape(n_envs, 1) * np.uint64(2)
                + np.array([0, 1], dtype=np.uint64)[None, :]) | _ACTUATION_STREAM
    z = _hash(np.asarray(keys, dtype=np.uint64).reshape(n_envs, 1), counters)
    normal = _NORMAL_TABLE[(z & _NORMAL_FIELD).astype(np.intp)]  # (N, 2)
    relative = np.array([noise.linear, noise.angular if diff else noise.linear])
    return commands + relative[None, :] * np.abs(commands) * normal


# -- the compiled loops: the numpy arithmetic above, element by element, the same bits --------
def _sensor_loops(ranges: np.ndarray, keys: np.ndarray, steps: np.ndarray, table: np.ndarray,
                  use_table: bool, dropout: np.uint64, spurious: np.uint64, max_range: float,
                  out: np.ndarray) -> None:
    n_envs, n_beams = ranges.shape
    field = np.uint64(0xFFFF)
    for env in range(n_envs):
        key = keys[env]
        first = np.uint64(steps[env]) * np.uint64(n_beams) + np.uint64(1)
        for beam in range(n_beams):
            z = key + (first + np.uint64(beam)) * _GOLDEN  # _hash, written out
            z ^= z >> _SHIFT_30
            z *= _MIX_1
            z ^= z >> _SHIFT_27
            z *= _MIX_2
            z ^= z >> _SHIFT_31
            truth = ranges[env, beam]
            value = truth
            if use_table:
                value = min(max(truth + table[np.intp(z & _NORMAL_FIELD)], 0.0), max_range)
            if truth >= max_range or ((z >> _SHIFT_16) & field) < dropout:
                value = max_range
            if ((z >> _SHIFT_32) & field) < spurious:
                value = ((np.float64(z >> _SHIFT_48) + 0.5) * (1.0 / _LEVELS)) * min(
                    truth, max_range)
            out[env, beam] = value


def _actuation_loops(commands: np.ndarray, keys: np.ndarray, steps: np.ndarray,
                     table: np.ndarray, first_relative: float, second_relative: float,
                     out: np.ndarray) -> None:
    for env in range(commands.shape[0]):
        for part in range(2):
            counter = (np.uint64(steps[env]) * np.uint64(2) + np.uint64(part)) | _ACTUATION_STREAM
            z = keys[env] + (counter + np.uint64(1)) * _GOLDEN
            z ^= z >> _SHIFT_30
            z *= _MIX_1
            z ^= z >> _SHIFT_27
            z *= _MIX_2
            z ^= z >> _SHIFT_31
            relative = first_relative if part == 0 else second_relative
            command = commands[env, part]
            out[env, part] = command + relative * abs(command) * table[
                np.intp(z & _NORMAL_FIELD)]


_KERNELS: dict[str, Any] = {}


def _compiled(loops: Any) -> Any:
    """``loops`` compiled by numba (once per process, cached on disk by numba)."""
    kernel = _KERNELS.get(loops.__name__)
    if kernel is None:
        import numba

        kernel = _KERNELS[loops.__name__] = numba.njit(cache=True, nogil=True)(loops)
    return kernel


def _sensor_kernel() -> Any:
    return _compiled(_sensor_loops)


def _actuation_kernel() -> Any:
    return _compiled(_actuation_loops)
