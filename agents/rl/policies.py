"""The policy network's action head: :class:`DiskPolicy`, stable-baselines3's
``ActorCriticPolicy`` with its Gaussian's mean squashed into the unit disk.

Why. The holonomic robot's action is a velocity ``(vx, vy)`` in ``[-1, 1]^2`` whose speed the
env caps at 1, so the distinct commands are the unit disk. SB3's ``MlpPolicy`` leaves the mean
unbounded and clips each component into the box. A mean that drifts past 1 (nothing in PPO's
loss holds it back) loses its direction to the clip: ``(3, 1)`` and ``(1.2, 1.1)`` both drive
at 45 degrees, and small changes of the network's output change nothing, so no gradient can
teach a small turn or a slower speed. Measured on the box-head ``models/ppo.zip`` of issue 16's
first two stages: its mean lay outside the box on 95% of Clutter steps (median norm 2.0), so it
drove at full speed in one of eight directions, and its Clutter collisions were full-speed runs
into an obstacle seen for several steps.

:class:`DiskPolicy` keeps the network and the distribution and changes one line: the mean is
``u tanh(|u|) / |u|`` of the network's output ``u``, which keeps ``u``'s direction, lies
inside the unit disk, and has a gradient everywhere (so a lower speed can be learned too).
Its parameters are those of ``MlpPolicy``, so a box-head model's weights load into it
(``iapf-nav train --init``); at the box model's typical ``|u| = 2`` the squashed speed is 0.96.

This module imports torch and stable-baselines3; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

import torch
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.type_aliases import Schedule

__all__ = ["DiskPolicy", "disk_squash"]


def disk_squash(u: torch.Tensor) -> torch.Tensor:
    """``u tanh(|u|) / |u|`` row by row: ``u``'s direction, a norm in [0, 1] (1 only where
    ``tanh`` rounds to 1 in float32, beyond ``|u|`` of about 9).

    Near 0 it is ``u`` (the identity to first order), so it is smooth and has no dead zone.
    """
    norm = torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    # tanh(n) / n -> 1 as n -> 0; the clamp keeps 0 / 0 out of the forward and backward pass
    return u * (torch.tanh(norm) / norm.clamp_min(1e-6)).where(norm > 1e-6, torch.ones_like(norm))


class DiskPolicy(ActorCriticPolicy):
    """``ActorCriticPolicy`` whose Gaussian mean is :func:`disk_squash` of the action net's
    output: for a 2-D action whose norm the env caps at 1 (the holonomic robot).

    :raises ValueError: an action space other than a 2-D Box, or a distribution other than a
        diagonal Gaussian (``use_sde``).
    """

    def _build(self, lr_schedule: Schedule) -> None:
        shape = self.action_space.shape
        if shape != (2,):
            raise ValueError(f"DiskPolicy: expected a 2-D action (vx, vy), got an action space "
                             f"of shape {shape}")
        if not isinstance(self.action_dist, DiagGaussianDistribution):
            raise ValueError(f"DiskPolicy: expected a diagonal Gaussian, got "
                             f"{type(self.action_dist).__name__} (use_sde is not supported)")
        super()._build(lr_schedule)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> Distribution:
        mean_actions = disk_squash(self.action_net(latent_pi))
        assert isinstance(self.action_dist, DiagGaussianDistribution)
        return self.action_dist.proba_distribution(mean_actions, self.log_std)
