"""What a learned policy remembers between steps, and the record of it inside the model zip.

Two kinds of memory (issue 12, item 2), each recorded in the saved zip so that every loader
(``ppo:PATH``, ``ppo-guided:PATH``, ``rppo:PATH``) rebuilds the same policy:

- **frame stacking**: the policy sees the last ``frame_stack`` observations, oldest first,
  concatenated (stable-baselines3's ``VecFrameStack`` at training time; :class:`FrameStack` here
  at evaluation, the same layout: at an episode's start the older frames are zeros);
- **recurrence**: sb3-contrib's ``RecurrentPPO`` (an LSTM in the actor and in the critic); its
  hidden state is carried across the steps of an episode and reset at each episode's start
  (:class:`ModelRunner`).

The record is the zip member :data:`POLICY_MEMBER` (stable-baselines3's loaders ignore unknown
members), a JSON object ``{"algo": "ppo" | "recurrent_ppo", "frame_stack": k}``. A zip without
it is a plain PPO without stacking (the models saved before this module).

Nothing here imports torch; :class:`ModelRunner` only calls the model's ``predict``.
"""

from __future__ import annotations

import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ALGOS",
    "MAX_RECORD_BYTES",
    "POLICY_MEMBER",
    "EpisodeRunner",
    "FrameStack",
    "ModelRunner",
    "PolicyMeta",
    "read_member",
    "read_policy_meta",
    "single_observation",
    "write_policy_meta",
]

POLICY_MEMBER = "iapf_policy.json"
ALGOS = ("ppo", "recurrent_ppo")
MAX_FRAME_STACK = 64
#: the most bytes a project record member (``iapf_policy.json``, ``iapf_guided.json``) may
#: inflate to: a record is a few hundred bytes, so 1 MiB is generous, and a zip bomb (a 2 MB
#: zip whose member inflates to 1.5 GiB took 3.4 GB of memory) is refused after reading at
#: most this much
MAX_RECORD_BYTES = 1 << 20


@dataclass(frozen=True)
class PolicyMeta:
    """How a saved model is run.

    :param algo: ``"ppo"`` (stable-baselines3) or ``"recurrent_ppo"`` (sb3-contrib).
    :param frame_stack: observations stacked per input, in ``[1, 64]`` (1: none).
    """

    algo: str = "ppo"
    frame_stack: int = 1

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo: expected one of {list(ALGOS)}, got {self.algo!r}")
        stack = self.frame_stack
        if (not isinstance(stack, int) or isinstance(stack, bool)
                or not 1 <= stack <= MAX_FRAME_STACK):
            raise ValueError(f"frame_stack: expected an integer in [1, {MAX_FRAME_STACK}], got "
                             f"{stack!r}")

    @property
    def recurrent(self) -> bool:
        """Whether the model carries a recurrent state."""
        return self.algo == "recurrent_ppo"


def write_policy_meta(path: str | Path, meta: PolicyMeta) -> None:
    """Add (or replace) :data:`POLICY_MEMBER` in the model zip at ``path``."""
    model_path = Path(path)
    with zipfile.ZipFile(model_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist()
                   if name != POLICY_MEMBER}
    temporary = model_path.with_name(model_path.name + ".tmp")
    try:
        with zipfile.ZipFile(temporary, "w", zipfile.ZIP_DEFLATED) as archive:
            for name, data in members.items():
                archive.writestr(name, data)
            archive.writestr(POLICY_MEMBER, json.dumps(
                {"algo": meta.algo, "frame_stack": meta.frame_stack}, indent=2))
        temporary.replace(model_path)
    finally:  # left only by a failure (a full disk): the zip at ``path`` is as it was
        temporary.unlink(missing_ok=True)


def _one_line(error: BaseException) -> str:
    """``str(error)`` on one line (its whitespace runs collapsed)."""
    return " ".join(str(error).split())


def short_repr(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to about ``limit`` characters (a record may hold 1 MiB)."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters)"


def read_member(path: str | Path, member: str, cap: int = MAX_RECORD_BYTES) -> bytes | None:
    """The bytes of zip member ``member`` of the file at ``path``, ``None`` if the zip has no
    such member. At most ``cap + 1`` bytes are inflated: a member larger than ``cap`` (by its
    declared size or by what it inflates to) is refused.

    :raises ValueError: naming the file and the member: not a readable zip, a damaged member
        (a CRC error, bad compressed data), or one larger than ``cap`` bytes.
    """
    model_path = Path(path)
    try:
        with zipfile.ZipFile(model_path) as archive:
            try:
                info = archive.getinfo(member)
            except KeyError:
                return None
            if info.file_size > cap:
                raise ValueError(f"{model_path}: {member}: expected a record of at most {cap:,} "
                                 f"bytes, got one of {info.file_size:,} bytes (refused unread)")
            with archive.open(info) as stream:
                data = stream.read(cap + 1)
    except ValueError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, RuntimeError,
            NotImplementedError, zlib.error) as error:
        raise ValueError(f"{model_path}: expected a model zip with a readable {member}, got "
                         f"{type(error).__name__}: {_one_line(error)}") from None
    if len(data) > cap:
        raise ValueError(f"{model_path}: {member}: expected a record of at most {cap:,} bytes, "
                         f"got one that inflates to more (refused after {cap + 1:,} bytes)")
    return data


def read_policy_meta(path: str | Path) -> PolicyMeta:
    """The :class:`PolicyMeta` of the model zip at ``path`` (the default without the member).

    :raises ValueError: the zip cannot be read, or the member is malformed (named).
    """
    model_path = Path(path)
    text = read_member(model_path, POLICY_MEMBER)
    if text is None:
        return PolicyMeta()
    try:
        data = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise ValueError(f"{model_path}: expected a model zip with a readable {POLICY_MEMBER}, "
                         f"got {type(error).__name__}: {_one_line(error)}") from None
    if not isinstance(data, dict) or set(data) - {"algo", "frame_stack"}:
        raise ValueError(f"{model_path}: {POLICY_MEMBER}: expected an object with 'algo' and "
                         f"'frame_stack', got {short_repr(data)}")
    try:
        return PolicyMeta(algo=data.get("algo", "ppo"), frame_stack=data.get("frame_stack", 1))
    except ValueError as error:
        raise ValueError(f"{model_path}: {POLICY_MEMBER}: {error}") from None


class FrameStack:
    """The last ``k`` observations of ``n`` parallel episodes, concatenated oldest first: the
    layout of stable-baselines3's ``VecFrameStack`` for 1-D observations.

    :param n: parallel episodes.
    :param size: entries of one observation.
    :param k: frames stacked.
    """

    def __init__(self, n: int, size: int, k: int) -> None:
        self.size = int(size)
        self.k = int(k)
        self.buffer = np.zeros((int(n), self.size * self.k), dtype=np.float32)

    def reset(self, index: int, observation: np.ndarray) -> np.ndarray:
        """Start episode ``index`` at ``observation`` (older frames zero); its stacked input."""
        self.buffer[index] = 0.0
        self.buffer[index, -self.size:] = observation
        return self.buffer[index].copy()

    def push(self, index: int, observation: np.ndarray) -> np.ndarray:
        """Append the next ``observation`` of episode ``index``; its stacked input."""
        row = self.buffer[index]
        row[: -self.size] = row[self.size:].copy()
        row[-self.size:] = observation
        return row.copy()


class ModelRunner:
    """One model acting on ``n`` parallel episodes, with its memory (frame stack, recurrent
    state) kept per episode and cleared by :meth:`start`.

    :param model: a loaded ``PPO`` or ``RecurrentPPO`` (anything with sb3's ``predict``).
    :param meta: how the model runs (:func:`read_policy_meta`).
    :param size: entries of one (un-stacked) observation.
    :param n: parallel episodes.
    """

    def __init__(self, model: Any, meta: PolicyMeta, size: int, n: int = 1) -> None:
        self.model = model
        self.meta = meta
        self.n = int(n)
        self.stack = FrameStack(self.n, size, meta.frame_stack)
        self.started = np.zeros(self.n, dtype=bool)
        self.fresh = np.ones(self.n, dtype=bool)  # the next predict is its episode's first
        self.state: Any = None

    def start(self, index: int, observation: np.ndarray) -> None:
        """Episode ``index`` starts at ``observation``: its memory is cleared."""
        self.stack.reset(index, np.asarray(observation, np.float32))
        self.started[index] = True
        self.fresh[index] = True

    def observe(self, index: int, observation: np.ndarray) -> None:
        """The next ``observation`` of episode ``index``."""
        if not self.started[index]:
            raise RuntimeError(f"observe: expected start({index}, ...) first, got no episode")
        self.stack.push(index, np.asarray(observation, np.float32))

    def act(self, deterministic: bool = True) -> np.ndarray:
        """Actions (n, action size) for every episode's latest observation; advances the
        recurrent state. Episodes not started get an action that is to be ignored."""
        if not self.meta.recurrent:
            action, _ = self.model.predict(self.stack.buffer, deterministic=deterministic)
            return np.asarray(action, dtype=np.float32).reshape(self.n, -1)
        action, self.state = self.model.predict(self.stack.buffer, state=self.state,
                                                episode_start=self.fresh.astype(np.float32),
                                                deterministic=deterministic)
        self.fresh[:] = False
        return np.asarray(action, dtype=np.float32).reshape(self.n, -1)


def single_observation(observation: np.ndarray) -> tuple[np.ndarray, bool]:
    """One observation, shape ``(n,)`` or ``(1, n)``, as a flat float32 array, and whether it
    came batched (the policy interface answers a ``(1, n)`` observation with a ``(1, 2)``
    action).

    :raises ValueError: any other shape.
    """
    obs = np.asarray(observation, dtype=np.float32)
    batched = obs.ndim == 2
    if obs.ndim not in (1, 2) or (batched and obs.shape[0] != 1):
        raise ValueError(f"observation: expected one observation, shape (n,) or (1, n), got "
                         f"{obs.shape}")
    return obs.reshape(-1), batched


class EpisodeRunner:
    """A :class:`ModelRunner` for one episode at a time, as the harness's policies use it:
    :meth:`clear` at each episode's start, then :meth:`act` on each observation in order.

    :param model: the loaded model.
    :param meta: how it runs.
    """

    def __init__(self, model: Any, meta: PolicyMeta) -> None:
        self.model = model
        self.meta = meta
        self._runner: ModelRunner | None = None

    def clear(self) -> None:
        """A new episode: the next :meth:`act` starts it, with no memory."""
        self._runner = None

    def act(self, observation: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """The action (2,), clipped to [-1, 1], for the episode's next (flat) observation."""
        if self._runner is None:
            self._runner = ModelRunner(self.model, self.meta, observation.size)
            self._runner.start(0, observation)
        else:
            self._runner.observe(0, observation)
        return np.clip(self._runner.act(deterministic)[0], -1.0, 1.0)
