"""``ppo-guided`` training on the native vector env: one global layer per env behind the adapter.

:class:`VecGuidedObservation` is :class:`agents.rl.guided.GuidedObservation` for a whole
stable-baselines3 ``VecEnv`` over :class:`agents.rl.vec.NativeVecEnv`: env ``i`` has its own
:class:`agents.rl.guided.Guide` (and shield), fed in order with that env's observations, so
every env sees exactly the guide entries, and takes exactly the residual and shielded actions,
that ``GuidedObservation`` around a single env would give it (tested against ``DummyVecEnv``
over ``GuidedObservation``, step for step). The layers run one after another in this process:
the simulator is batched, the planning is not, and it is now most of a guided step's cost.

This module imports stable-baselines3; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from agents.planners.global_layer import GlobalLayerParams
from agents.planners.safety import SafetyShield, ShieldParams
from agents.rl.guided import GUIDE_SIZE, Guide, guide_space, residual_action, shielded_action

__all__ = ["VecGuidedObservation"]


class VecGuidedObservation(VecEnvWrapper):
    """The guide entries appended to every env's observation, the residual and the shield
    applied to every env's action (see the module docstring).

    :param venv: a ``VecEnv`` (or wrappers around one) whose ``reset_infos[i]`` holds env
        ``i``'s reset info after each reset, automatic ones included
        (:class:`agents.rl.vec.NativeVecEnv`), and whose observations are the env's own
        layout.
    :param params: the global layer's parameters.
    :param residual: actions are residuals on the pursuit of the lookahead point.
    :param shield: the shield's parameters, or ``None`` for no shield.
    """

    def __init__(self, venv: VecEnv, params: GlobalLayerParams | None = None,
                 residual: bool = False, shield: ShieldParams | None = None) -> None:
        super().__init__(venv, observation_space=guide_space(venv.observation_space))
        self.guides = [Guide(params) for _ in range(self.num_envs)]
        self.residual = bool(residual)
        self.shields = None if shield is None else [SafetyShield(shield)
                                                    for _ in range(self.num_envs)]
        self._features = np.zeros((self.num_envs, GUIDE_SIZE), dtype=np.float32)

    def _start(self, index: int) -> None:
        guide = self.guides[index]
        guide.reset(self._reset_info(index))
        if self.shields is not None and guide.episode is not None:
            self.shields[index].reset(guide.episode)

    def _reset_info(self, index: int) -> dict[str, Any]:
        base = self.venv  # wrappers keep reset_infos of their own: ask the env underneath
        while isinstance(base, VecEnvWrapper):
            base = base.venv
        infos = getattr(base, "reset_infos", None)
        if infos is None or not infos[index]:
            raise ValueError("VecGuidedObservation: expected a VecEnv with each env's reset "
                             "info in reset_infos (NativeVecEnv), got none")
        return infos[index]

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        for index in range(self.num_envs):
            self._start(index)
        return self._augment(observations)

    def step_async(self, actions: np.ndarray) -> None:
        if self.residual or self.shields is not None:
            commands = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, 2)
            if not np.all(np.isfinite(commands)):
                index = int(np.flatnonzero(~np.isfinite(commands).all(axis=1))[0])
                raise ValueError(f"actions[{index}]: expected 2 finite numbers, got "
                                 f"{commands[index].tolist()}")
            out = np.empty_like(commands)
            for index in range(self.num_envs):
                action = (residual_action(self._features[index], commands[index])
                          if self.residual else commands[index])
                if self.shields is not None:
                    action = shielded_action(self.guides[index], self.shields[index], action)
                out[index] = action
            actions = out
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        features = np.empty((self.num_envs, GUIDE_SIZE), dtype=np.float32)
        for index in range(self.num_envs):
            if dones[index]:  # the last observation advances the old episode's layer
                terminal = infos[index]["terminal_observation"]
                last = self.guides[index].features(terminal)
                infos[index]["terminal_observation"] = np.concatenate(
                    [np.asarray(terminal, dtype=np.float32), last])
                self._start(index)
            features[index] = self.guides[index].features(observations[index])
        self._features = features
        return (np.concatenate([np.asarray(observations, dtype=np.float32), features], axis=1),
                rewards, dones, infos)

    def _augment(self, observations: np.ndarray) -> np.ndarray:
        for index in range(self.num_envs):
            self._features[index] = self.guides[index].features(observations[index])
        return np.concatenate([np.asarray(observations, dtype=np.float32), self._features],
                              axis=1)
