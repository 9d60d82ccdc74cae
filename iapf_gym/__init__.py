"""iapf-gym: a Gymnasium benchmark for obstacle avoidance where classical potential fields fail.

Importing the package registers the environments (idempotently)::

    import gymnasium as gym
    import iapf_gym  # noqa: F401

    env = gym.make("IAPF-Nav-v0")

In a process that never imports the package (a Ray or RLlib worker, a spawned subprocess, a
tool that takes an env id), a plain id is Gymnasium's ``NameNotFound``: Gymnasium 1.x has no
env plugins (the ``gymnasium.envs`` entry points of 0.26 were removed in 1.0), so write the id
with the package in front, ``gym.make("iapf_gym:IAPF-Nav-v0")`` (``make_vec`` too), and
Gymnasium imports it, which registers the ids, before it looks the id up.

The ids are registered without ``max_episode_steps``: the env truncates by itself at the
scenario's step limit (``info["max_episode_steps"]``, see
:meth:`iapf_gym.scenario.Scenario.max_episode_steps`), which Gymnasium's fixed ``TimeLimit``
cannot express. For the same reason ``gymnasium.wrappers.TimeAwareObservation`` refuses the
env; :class:`iapf_gym.wrappers.TimeFeature` is the time feature that reads each episode's limit.
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from iapf_gym.difficulty import difficulty
from iapf_gym.env import IAPFNavEnv, resolve_scenario
from iapf_gym.generators import GENERATORS, is_solvable
from iapf_gym.kinematics import DriveLimits
from iapf_gym.rewards import RewardWeights
from iapf_gym.scenario import MAX_OBSTACLES, MAX_WORLD_SIDE, MIN_EPISODE_STEPS, Obstacle, Scenario

__version__ = "0.1.0"

#: registered env id -> scenario generator
ENV_IDS: dict[str, str] = {
    "IAPF-Nav-v0": "paper",
    "IAPF-Nav-Trap-v0": "trap",
    "IAPF-Nav-Unknown-v0": "unknown",
    "IAPF-Nav-Dynamic-v0": "dynamic",
}

#: the hard suites (issue 10), registered like ENV_IDS but kept apart so that the standard
#: benchmark (``iapf-nav compare``) still means the four above
HARD_ENV_IDS: dict[str, str] = {
    "IAPF-Nav-Clutter-v0": "clutter",
    "IAPF-Nav-Narrow-v0": "narrow",
    "IAPF-Nav-Maze-v0": "maze",
    "IAPF-Nav-Crowd-v0": "crowd",
    "IAPF-Nav-Large-v0": "large",
    # the crowd suites (issue 21): many, or fast, movers blind to the robot
    "IAPF-Nav-DenseCrowd-v0": "dense_crowd",
    "IAPF-Nav-Crossing-v0": "crossing",
}

#: the standard suites with the differential-drive robot (issue 19, :mod:`iapf_gym.kinematics`):
#: registered with ``kinematics="diff"``; every other id takes ``kinematics="diff"`` as a kwarg
DIFF_ENV_IDS: dict[str, str] = {
    "IAPF-Nav-Diff-v0": "paper",
    "IAPF-Nav-Trap-Diff-v0": "trap",
    "IAPF-Nav-Unknown-Diff-v0": "unknown",
    "IAPF-Nav-Dynamic-Diff-v0": "dynamic",
}


def _register() -> None:
    for env_id, generator in {**ENV_IDS, **HARD_ENV_IDS, **DIFF_ENV_IDS}.items():
        if env_id in registry:
            continue
        kwargs: dict[str, str] = {"scenario": generator}
        if env_id in DIFF_ENV_IDS:
            kwargs["kinematics"] = "diff"
        # no max_episode_steps: the step limit is the scenario's, applied by the env itself
        register(id=env_id, entry_point="iapf_gym.env:IAPFNavEnv",
                 vector_entry_point="iapf_gym.vector:IAPFNavVectorEnv", kwargs=kwargs)


_register()

__all__ = [
    "DIFF_ENV_IDS",
    "ENV_IDS",
    "GENERATORS",
    "HARD_ENV_IDS",
    "MAX_OBSTACLES",
    "MAX_WORLD_SIDE",
    "MIN_EPISODE_STEPS",
    "DriveLimits",
    "IAPFNavEnv",
    "Obstacle",
    "RewardWeights",
    "Scenario",
    "difficulty",
    "is_solvable",
    "resolve_scenario",
]
