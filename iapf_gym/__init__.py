"""iapf-gym: a Gymnasium benchmark for obstacle avoidance where classical potential fields fail.

Importing the package registers the environments (idempotently)::

    import gymnasium as gym
    import iapf_gym  # noqa: F401

    env = gym.make("IAPF-Nav-v0")
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from iapf_gym.env import IAPFNavEnv, resolve_scenario
from iapf_gym.generators import GENERATORS, is_solvable
from iapf_gym.rewards import RewardWeights
from iapf_gym.scenario import Obstacle, Scenario

__version__ = "0.1.0"

MAX_EPISODE_STEPS = 1000  # 100 s at dt = 0.1 s: several times the longest shortest path

#: registered env id -> scenario generator
ENV_IDS: dict[str, str] = {
    "IAPF-Nav-v0": "paper",
    "IAPF-Nav-Trap-v0": "trap",
    "IAPF-Nav-Unknown-v0": "unknown",
    "IAPF-Nav-Dynamic-v0": "dynamic",
}


def _register() -> None:
    for env_id, generator in ENV_IDS.items():
        if env_id in registry:
            continue
        register(id=env_id, entry_point="iapf_gym.env:IAPFNavEnv",
                 kwargs={"scenario": generator}, max_episode_steps=MAX_EPISODE_STEPS)


_register()

__all__ = [
    "ENV_IDS",
    "GENERATORS",
    "MAX_EPISODE_STEPS",
    "IAPFNavEnv",
    "Obstacle",
    "RewardWeights",
    "Scenario",
    "is_solvable",
    "resolve_scenario",
]
