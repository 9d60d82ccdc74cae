"""Pure pursuit of the global layer's lookahead point, optionally under IAPF's safety filter.

This is the *base* of the residual ``ppo-guided`` policy (:mod:`agents.rl.guided`) with a
zero residual: what that policy would do if its network always output 0. It is the ablation
that tells what the learned part adds: the same global layer (map, A*, replanning,
:mod:`agents.planners.global_layer`), the lookahead point ``target`` pursued as
``max_speed * o / max(1, |o|)`` with ``o = clip((target - position) / lookahead, -5, 5)``
(full speed towards the point, slower within one lookahead of the goal; the clip is that of
the guide entries), standing still while there is no path, and, with ``shield``, IAPF's safety
filter (:class:`agents.planners.safety.SafetyShield`) on the command. No field, no learning.

Harness specs: ``pursuit`` (no shield) and ``pursuit-shield``.
"""

from __future__ import annotations

import numpy as np

from agents.planners.global_layer import GlobalLayerParams, GlobalStep, LayeredPolicy
from agents.planners.policy import EpisodeInfo, Perception
from agents.planners.safety import SafetyShield, ShieldParams
from agents.planners.unicycle import DriveCommand

__all__ = ["PURSUIT_CLIP", "PursuitPolicy"]

PURSUIT_CLIP = 5.0  # lookaheads: agents.rl.guided.GUIDE_CLIP, the guide entries' clip


class PursuitPolicy(LayeredPolicy):
    """The global layer plus pure pursuit of its lookahead point (module docstring).

    :param shield: pass the command through IAPF's safety filter.
    :param layer_params: the global layer's parameters (``GlobalLayerParams()``: ppo-guided's).
    :param shield_params: the filter's parameters (IAPF's by default).
    """

    def __init__(self, shield: bool = True, layer_params: GlobalLayerParams | None = None,
                 shield_params: ShieldParams | None = None) -> None:
        super().__init__(layer_params or GlobalLayerParams())
        self.lookahead = (layer_params or GlobalLayerParams()).lookahead
        self.shield = SafetyShield(shield_params) if shield else None

    def _on_reset(self, episode: EpisodeInfo) -> None:
        super()._on_reset(episode)
        if self.shield is not None:
            self.shield.reset(episode)

    def _local_command(self, perception: Perception, step: GlobalStep
                       ) -> np.ndarray | DriveCommand:
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        command = np.zeros(2)
        if step.target is not None:
            offset = np.clip((np.asarray(step.target) - perception.position) / self.lookahead,
                             -PURSUIT_CLIP, PURSUIT_CLIP)
            norm = float(np.hypot(offset[0], offset[1]))
            command = (offset / norm if norm > 1.0 else offset) * episode.max_speed
        if self.shield is not None:
            command = self.shield.apply(perception.position, command, step, perception.ranges)
            if episode.is_diff:  # and the (v, w) it turns into, on the arc it will drive
                return self.shield.apply_drive(perception, self.drive_of(command, perception),
                                               step)
        return command
