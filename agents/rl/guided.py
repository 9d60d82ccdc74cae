"""``ppo-guided``: a learned local planner under IAPF's global layer (issue 12, item 3).

The paper's method (section 4, Figure 2) is a global layer (map from the lidar, A* path,
replanning, eqs. 11-13) feeding a hand-made local field (eqs. 1-10). Here the same global
layer (:class:`agents.planners.global_layer.GlobalLayer`) feeds a PPO policy instead: the
policy sees the env's observation plus :data:`GUIDE_SIZE` guide entries computed from the
layer's output at every control step, and outputs the velocity.

Guide entries (layout version :data:`GUIDE_LAYOUT_VERSION`), appended after the env's
``4 + n_beams`` entries:

====  ==========================================================================================
0, 1  the lookahead point relative to the robot, ``(target - position) / lookahead``
      (about unit length on the path), clipped to ``[-GUIDE_CLIP, GUIDE_CLIP]``; 0 without path
2     the distance ``d`` [m] from the robot to the current path, as ``d / (1 + d)``; 1 without
3     the no-path flag: 1 while the layer has no path (waiting or stopped), else 0
4     the path length left ``r`` [m] as ``r / (r + REMAINING_SCALE)``; 1 without a path
====  ==========================================================================================

**Residual action** (``residual=True``, recorded in the zip): the env receives
``clip(base + action, -1, 1)``, where ``base`` is the pursuit of the lookahead point, entries
0 and 1 with their norm capped at 1 (full speed towards the point, slowing as it nears the goal;
0 without a path), and ``action`` the policy's output. The policy's initial output is about 0,
so training starts from a policy that already follows the global path, and the network learns
what the paper's repulsive field does by hand: the deviation from the path near obstacles
(residual policy learning: Silver et al. 2018, "Residual Policy Learning"; Johannink et al.
2019). The output spans [-1, 1]^2, so the residual can override the pursuit entirely.

**Shield** (``shield``, recorded in the zip with its parameters): the action then passes
through IAPF's own safety filter (:class:`agents.planners.safety.SafetyShield`, a control
barrier function on the approach to walls, known obstacles and sensed returns, movers' approach
speed included), in training and in evaluation alike. With it the comparison with IAPF is
local field against learned policy under the same global layer *and* the same safety filter.

:class:`GuidedObservation` wraps a single env for training; :class:`GuidedPPOPolicy` is the
harness's ``ppo-guided:PATH``: the model and a layer built from the parameters stored in the
model's zip (member :data:`GUIDE_MEMBER`, which stable-baselines3's loader ignores), so the
evaluation always meets the layer the model was trained with, on the unmodified env.

Imports neither torch nor stable-baselines3 at the top (the loaders import them when called).
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.planners.global_layer import GlobalLayer, GlobalLayerParams, GlobalStep
from agents.planners.policy import EpisodeInfo, Perception, PlanRecord, decode_observation
from agents.planners.safety import PredictionParams, SafetyShield, ShieldParams

__all__ = [
    "GUIDE_CLIP",
    "GUIDE_LAYOUT_VERSION",
    "GUIDE_MEMBER",
    "GUIDE_PARAM_LIMITS",
    "GUIDE_SIZE",
    "Guide",
    "GuideMeta",
    "GuidedObservation",
    "GuidedPPOPolicy",
    "check_guide_params",
    "guide_space",
    "params_from_dict",
    "params_to_dict",
    "pursuit_action",
    "read_guide",
    "read_guide_meta",
    "residual_action",
    "shielded_action",
    "write_guide_meta",
]

GUIDE_LAYOUT_VERSION = 1
GUIDE_SIZE = 5
GUIDE_CLIP = 5.0  # lookaheads: the target is ~1 lookahead away on the path, farther off it
REMAINING_SCALE = 5.0  # [m] the path length left at which entry 4 is 0.5
GUIDE_MEMBER = "iapf_guided.json"


# -- the layer's parameters in JSON -----------------------------------------------------------
def params_to_dict(params: GlobalLayerParams) -> dict[str, Any]:
    """``GlobalLayerParams`` as plain JSON types (the cost model nested)."""
    return dataclasses.asdict(params)


def params_from_dict(data: Mapping[str, Any]) -> GlobalLayerParams:
    """The inverse of :func:`params_to_dict`.

    :raises ValueError: unknown or invalid fields (named).
    """
    known = {f.name for f in dataclasses.fields(GlobalLayerParams)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"global layer params: expected fields among {sorted(known)}, got "
                         f"unknown {unknown}")
    values = dict(data)
    if "cost_model" in values:
        cost = values["cost_model"]
        cost_model = type(GlobalLayerParams().cost_model)  # the layer's, not imported here
        cost_known = {f.name for f in dataclasses.fields(cost_model)}
        if not isinstance(cost, Mapping) or set(cost) - cost_known:
            raise ValueError(f"global layer params: cost_model: expected a mapping with fields "
                             f"among {sorted(cost_known)}, got {cost!r}")
        values["cost_model"] = cost_model(**cost)
    return GlobalLayerParams(**values)


#: the range a stored layer parameter must lie in (``(low, high)``, inclusive; every one is
#: also finite and as ``GlobalLayerParams`` requires): wide enough for any layer that plans in
#: an IAPF-Nav world, narrow enough to refuse nonsense (a ``lookahead`` of 1e300 m or a
#: ``resolution`` of 1e6 m loaded silently and gave 0% success). Units as in
#: :class:`agents.planners.global_layer.GlobalLayerParams`.
GUIDE_PARAM_LIMITS: dict[str, tuple[float, float]] = {
    "resolution": (0.01, 1.0),  # [m] a cell; the robot's diameter is 0.4 m
    "lookahead": (0.05, 10.0),  # [m]
    "replan_interval": (0.01, 3600.0),  # [s]
    "stall_window": (0.01, 3600.0),  # [s]
    "stall_distance": (0.0, 10.0),  # [m]
    "retry_interval": (0.01, 3600.0),  # [s]
    "max_retries": (0, 100_000),
    "review_interval": (0.01, 3600.0),  # [s]
    "switch_margin": (0.0, 1000.0),  # [m]
    "cost_model.lethal_tolerance": (0.0, 1.0),  # [m]
    "cost_model.inflation_distance": (0.001, 10.0),  # [m]
    "cost_model.inflation_gain": (0.0, 1000.0),
    "cost_model.decay_length": (0.001, 10.0),  # [m]
}


def check_guide_params(params: GlobalLayerParams) -> None:
    """Every parameter within :data:`GUIDE_PARAM_LIMITS`.

    :raises ValueError: the first one outside, named, with its range.
    """
    for name, (low, high) in GUIDE_PARAM_LIMITS.items():
        owner: Any = params
        for part in name.split("."):
            owner = getattr(owner, part)
        value = owner
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                math.isfinite(value) and low <= value <= high):
            raise ValueError(f"global layer params: {name}: expected a number in [{low:g}, "
                             f"{high:g}], got {value!r}")


@dataclasses.dataclass(frozen=True)
class GuideMeta:
    """What a ``ppo-guided`` zip records: the layer's parameters and the action form."""

    params: GlobalLayerParams
    residual: bool = False
    shield: ShieldParams | None = None


def _read_shield(shield: Any, where: str) -> ShieldParams:
    """A record's ``shield`` object as :class:`ShieldParams`. A record without ``prediction``
    was written before the shield predicted movers (issue 21) and keeps the reactive shield
    its model was trained with (``prediction=None``), so a shipped model acts as it did."""
    from agents.rl.memory import short_repr

    required = {"clearance", "time", "range"}
    if not isinstance(shield, dict) or not required <= set(shield) <= required | {"prediction"}:
        raise ValueError(f"{where}: expected 'shield' null or an object with clearance, "
                         f"time, range and optionally prediction, got {short_repr(shield)}")
    prediction = shield.get("prediction")
    try:
        if prediction is not None:
            if not isinstance(prediction, dict):
                raise ValueError(f"shield prediction: expected null or an object, got "
                                 f"{short_repr(prediction)}")
            prediction = PredictionParams(**prediction)
        return ShieldParams(**{**shield, "prediction": prediction})
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: {' '.join(str(error).split())}") from None


def write_guide_meta(path: str | Path, params: GlobalLayerParams, residual: bool = False,
                     shield: ShieldParams | None = None) -> None:
    """Append :data:`GUIDE_MEMBER` (layout version, the layer's parameters, whether the
    action is a residual on the pursuit, and the shield's parameters or ``null``) to the model
    zip at ``path``.

    :raises ValueError: the zip has the member already.
    """
    with zipfile.ZipFile(path, "a") as archive:
        if GUIDE_MEMBER in archive.namelist():
            raise ValueError(f"{path}: expected a model zip without {GUIDE_MEMBER}, got one "
                             f"that has it already")
        archive.writestr(GUIDE_MEMBER, json.dumps({
            "layout_version": GUIDE_LAYOUT_VERSION, "guide_size": GUIDE_SIZE,
            "residual": bool(residual),
            "shield": None if shield is None else dataclasses.asdict(shield),
            "global_layer_params": params_to_dict(params)},
            indent=2))


def read_guide(path: str | Path) -> GuideMeta:
    """The :class:`GuideMeta` stored in a ``ppo-guided`` model zip (``residual`` False when
    the zip predates it).

    :raises FileNotFoundError: no file at ``path``.
    :raises ValueError: naming the file and the member, on one line: not a zip, no
        :data:`GUIDE_MEMBER` (a plain PPO model), a damaged or oversized member
        (:func:`agents.rl.memory.read_member`), not a JSON object, another layout version,
        missing or malformed ``global_layer_params`` (parameters outside
        :data:`GUIDE_PARAM_LIMITS` included), or a malformed ``residual`` or ``shield``.
    """
    from agents.rl.memory import read_member, short_repr

    model_path = Path(path)
    if not model_path.is_file():
        raise FileNotFoundError(f"expected a ppo-guided model file, got no file at {model_path}")
    if not zipfile.is_zipfile(model_path):
        raise ValueError(f"expected a ppo-guided model zip at {model_path}, got a file that is "
                         f"not a zip archive")
    text = read_member(model_path, GUIDE_MEMBER)
    if text is None:
        raise ValueError(f"expected a ppo-guided model (zip member {GUIDE_MEMBER}) at "
                         f"{model_path}, got a zip without it (a plain PPO model: use "
                         f"ppo:PATH)")
    where = f"{model_path}: {GUIDE_MEMBER}"
    try:
        meta = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as error:
        raise ValueError(f"{where}: expected a JSON record, got {type(error).__name__}: "
                         f"{' '.join(str(error).split())}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: expected a JSON object, got {short_repr(meta)}")
    version = meta.get("layout_version")
    if version != GUIDE_LAYOUT_VERSION or meta.get("guide_size") != GUIDE_SIZE:
        raise ValueError(f"{where}: expected guide layout version {GUIDE_LAYOUT_VERSION} "
                         f"with {GUIDE_SIZE} entries, got version {short_repr(version)} with "
                         f"{short_repr(meta.get('guide_size'))}")
    residual = meta.get("residual", False)
    if not isinstance(residual, bool):
        raise ValueError(f"{where}: expected 'residual' true or false, got "
                         f"{short_repr(residual)}")
    shield = meta.get("shield")
    if shield is not None:
        shield = _read_shield(shield, where)
    if "global_layer_params" not in meta:
        raise ValueError(f"{where}: expected 'global_layer_params' (the global layer's "
                         f"parameters), got none")
    data = meta["global_layer_params"]
    if not isinstance(data, dict):
        raise ValueError(f"{where}: global_layer_params: expected an object, got "
                         f"{short_repr(data)}")
    try:
        params = params_from_dict(data)
        check_guide_params(params)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{where}: {' '.join(str(error).split())}") from None
    return GuideMeta(params, residual, shield)


def read_guide_meta(path: str | Path) -> GlobalLayerParams:
    """The global layer's parameters stored in a ``ppo-guided`` model zip (see
    :func:`read_guide`)."""
    return read_guide(path).params


def pursuit_action(features: np.ndarray) -> np.ndarray:
    """The base action of a residual policy: guide entries 0 and 1 (the lookahead point over
    the lookahead distance) with the norm capped at 1; zeros without a path."""
    offset = np.asarray(features[:2], dtype=np.float64)
    norm = float(np.hypot(offset[0], offset[1]))
    return (offset / norm if norm > 1.0 else offset).astype(np.float32)


def residual_action(features: np.ndarray, action: np.ndarray) -> np.ndarray:
    """``clip(pursuit_action(features) + action, -1, 1)``."""
    return np.clip(pursuit_action(features) + np.asarray(action, dtype=np.float32).reshape(2),
                   -1.0, 1.0).astype(np.float32)


# -- the guide entries ------------------------------------------------------------------------
def _distance_to_path(position: np.ndarray, path: np.ndarray) -> float:
    """Distance [m] from ``position`` to the polyline ``path`` (M, 2)."""
    if len(path) == 1:
        return float(np.linalg.norm(position - path[0]))
    start, end = path[:-1], path[1:]
    segment = end - start
    length2 = np.einsum("ij,ij->i", segment, segment)
    t = np.clip(np.einsum("ij,ij->i", position - start, segment)
                / np.maximum(length2, 1e-12), 0.0, 1.0)
    nearest = start + t[:, None] * segment
    return float(np.min(np.linalg.norm(position - nearest, axis=1)))


class Guide:
    """One :class:`GlobalLayer` run alongside one env, turning each observation into the guide
    entries of the module docstring.

    ``reset(info)`` after every ``env.reset``; ``features(observation)`` once per observation,
    in order (the reset's, then each step's): it advances the layer by one control step.

    :param params: the layer's parameters; ``GlobalLayerParams()`` by default.
    """

    def __init__(self, params: GlobalLayerParams | None = None) -> None:
        self.params = params or GlobalLayerParams()
        self.layer = GlobalLayer(self.params)
        self.episode: EpisodeInfo | None = None
        self.last: GlobalStep | None = None
        self._perception: Perception | None = None
        self._parts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._step = 0

    @property
    def perception(self) -> Perception | None:
        """The latest observation decoded (``None`` before the first features)."""
        if self._parts is not None:
            self._perception = Perception(*self._parts)
            self._parts = None
        return self._perception

    @perception.setter
    def perception(self, value: Perception | None) -> None:
        self._perception = value
        self._parts = None

    def advanced(self, step: GlobalStep, position: np.ndarray, velocity: np.ndarray,
                 ranges: np.ndarray, directions: np.ndarray) -> None:
        """Record a layer step made for this guide by a batched caller
        (:class:`agents.rl.guided_vec.VecGuidedObservation`), as :meth:`features` does: the
        step count, the layer's step, and the decoded observation (its
        :class:`agents.planners.policy.Perception` built when read)."""
        self._step += 1
        self.last = step
        self._perception = None
        self._parts = (position, velocity, ranges, directions)

    def reset(self, info: Mapping[str, Any]) -> None:
        """Start an episode from the reset ``info`` (plans from the start)."""
        self.episode = EpisodeInfo.from_info(info)
        self.layer.reset(self.episode)
        self.last = None
        self.perception = None
        self._step = 0

    def features(self, observation: np.ndarray) -> np.ndarray:
        """The :data:`GUIDE_SIZE` guide entries (float32) for ``observation``.

        :raises RuntimeError: before the first :meth:`reset`.
        """
        if self.episode is None:
            raise RuntimeError("features: expected reset(info) after env.reset, got no episode")
        perception = decode_observation(self.episode, observation)
        step = self.layer.update(perception.position, perception.ranges, self._step)
        self._step += 1
        self.last = step
        self.perception = perception
        path = self.layer.path
        if step.target is None or path is None or len(path) == 0:
            return np.array([0.0, 0.0, 1.0, 1.0, 1.0], dtype=np.float32)
        offset = np.clip((np.asarray(step.target) - perception.position) / self.params.lookahead,
                         -GUIDE_CLIP, GUIDE_CLIP)
        distance = _distance_to_path(perception.position, np.asarray(path, dtype=np.float64))
        remaining = step.remaining if math.isfinite(step.remaining) else math.inf
        remaining_feature = 1.0 if math.isinf(remaining) else remaining / (
            remaining + REMAINING_SCALE)
        return np.array([offset[0], offset[1], distance / (1.0 + distance), 0.0,
                         remaining_feature], dtype=np.float32)


def shielded_action(guide: Guide, shield: SafetyShield, action: np.ndarray) -> np.ndarray:
    """``action`` (in [-1, 1]^2, a velocity over max speed as the env reads it) through the
    shield, at the guide's latest observation and layer step."""
    episode, step, perception = guide.episode, guide.last, guide.perception
    if episode is None or step is None or perception is None:
        raise RuntimeError("shielded_action: expected the guide's features of an observation "
                           "first, got none")
    command = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
    command *= episode.max_speed
    speed = float(np.hypot(command[0], command[1]))
    if speed > episode.max_speed:
        command *= episode.max_speed / speed
    filtered = shield.apply(perception.position, command, step, perception.ranges)
    return np.clip(filtered / episode.max_speed, -1.0, 1.0).astype(np.float32)


def guide_space(space: gym.spaces.Space[Any]) -> gym.spaces.Box:
    """The env's observation ``Box`` extended by the guide entries' bounds."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"observation_space: expected a 1-D Box, got {space}")
    low = np.concatenate([space.low, [-GUIDE_CLIP, -GUIDE_CLIP, 0.0, 0.0, 0.0]])
    high = np.concatenate([space.high, [GUIDE_CLIP, GUIDE_CLIP, 1.0, 1.0, 1.0]])
    return gym.spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)


class GuidedObservation(gym.Wrapper):  # type: ignore[type-arg]
    """The env's observation with the guide entries appended (for training).

    Reward, termination and ``info`` pass through; wrap it outermost (the proximity shaping
    reads the lidar from the env's own layout).

    :param env: an IAPF-Nav env.
    :param params: the global layer's parameters.
    :param residual: the action is a residual on the pursuit of the lookahead point
        (:func:`residual_action` of the latest guide entries) rather than the velocity itself.
    :param shield: the action (after the residual) then passes through IAPF's safety filter
        with these parameters (:func:`shielded_action`); ``None``: no shield.
    """

    def __init__(self, env: gym.Env, params: GlobalLayerParams | None = None,
                 residual: bool = False, shield: ShieldParams | None = None) -> None:
        super().__init__(env)
        self.guide = Guide(params)
        self.residual = bool(residual)
        self.shield = None if shield is None else SafetyShield(shield)
        self.observation_space = guide_space(env.observation_space)
        self._features = np.zeros(GUIDE_SIZE, dtype=np.float32)

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self.guide.reset(info)
        if self.shield is not None and self.guide.episode is not None:
            self.shield.reset(self.guide.episode)
        return self._augment(observation), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.residual or self.shield is not None:
            command = np.asarray(action, dtype=np.float32)
            if command.shape not in ((2,), (1, 2)) or not np.all(np.isfinite(command)):
                raise ValueError(f"action: expected 2 finite numbers, got {action!r}")
            action = residual_action(self._features, command) if self.residual else command
            if self.shield is not None:
                action = shielded_action(self.guide, self.shield, action)
        observation, reward, terminated, truncated, info = self.env.step(action)
        return self._augment(observation), float(reward), terminated, truncated, info

    def _augment(self, observation: np.ndarray) -> np.ndarray:
        self._features = self.guide.features(observation)
        return np.concatenate([np.asarray(observation, dtype=np.float32), self._features])


# -- the policy for the harness ---------------------------------------------------------------
class GuidedPPOPolicy:
    """A ``ppo-guided`` model and its global layer behind the policy interface of
    :mod:`agents.planners.policy`, acting on the unmodified env's observation.

    The model's memory (frame stack, recurrent state; :mod:`agents.rl.memory`) and the layer
    start afresh at every :meth:`reset`.

    :param path: the model zip (with :data:`GUIDE_MEMBER`).
    :param model: an already loaded model of that file (the harness caches it), or ``None``
        to load it here.
    """

    def __init__(self, path: str | Path, model: Any = None) -> None:
        from agents.rl.loading import check_model_fits, load_ppo
        from agents.rl.memory import EpisodeRunner, read_policy_meta

        guide = read_guide(path)
        self.meta = read_policy_meta(path)
        if model is None:
            model = load_ppo(path)
        check_model_fits(model, path, self.meta, guided=True)
        self.model = model
        self.residual = guide.residual
        self.guide = Guide(guide.params)
        self.shield = None if guide.shield is None else SafetyShield(guide.shield)
        self._runner = EpisodeRunner(model, self.meta)

    @property
    def layer(self) -> GlobalLayer:
        """The global layer."""
        return self.guide.layer

    @property
    def path(self) -> np.ndarray | None:
        """The layer's current path (M, 2) [m], or ``None``."""
        return self.guide.layer.path

    @property
    def plans(self) -> list[PlanRecord]:
        """Every (re)plan of the episode."""
        return self.guide.layer.plans

    @property
    def replans(self) -> list[PlanRecord]:
        """The plans after the initial one."""
        return self.guide.layer.replans

    def reset(self, info: Mapping[str, Any]) -> None:
        """Episode start: the layer plans from the reset ``info``; the memory is cleared."""
        self.guide.reset(info)
        if self.shield is not None and self.guide.episode is not None:
            self.shield.reset(self.guide.episode)
        self._runner.clear()

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, Any]:
        """Action in [-1, 1]^2 for one observation (shape (n,) or (1, n)).

        :raises RuntimeError: if :meth:`reset` was never called.
        """
        from agents.rl.memory import single_observation

        flat, batched = single_observation(observation)
        features = self.guide.features(flat)
        action = self._runner.act(np.concatenate([flat, features]), deterministic)
        if self.residual:
            action = residual_action(features, action)
        if self.shield is not None:
            action = shielded_action(self.guide, self.shield, action)
        return (action.reshape(1, -1) if batched else action.reshape(-1)), None
