"""Starting a run from a saved model whose input is narrower: :func:`graft_parameters`.

A model trained without the near-range features (``PPOConfig.near_range`` 0) has first layers
that read ``n`` inputs; the same network with them reads ``n + n_beams``, the nearness entries
appended last (:class:`agents.rl.features.GoalFeatures`). Copying the old weights into the
first ``n`` columns and zeros into the rest gives a policy and value function equal to the old
ones at the start, so the run continues the old model's training rather than starting over.
Both functions take what ``stable_baselines3.common.save_util.load_from_zip_file`` read, so
that ``iapf-nav train --init`` reads the zip once.

This module imports torch; import it lazily (the ``rl`` extra).
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["FIRST_LAYERS", "graft_parameters", "saved_near_range"]

#: the policy's first layers, the only ones whose input widens
FIRST_LAYERS = ("mlp_extractor.policy_net.0.weight", "mlp_extractor.value_net.0.weight")


def saved_near_range(data: dict[str, Any] | None) -> float:
    """The ``near_range`` [m] a saved model's features extractor was built with (0: none),
    from the zip's data (the first item of ``load_from_zip_file``)."""
    kwargs = (data or {}).get("policy_kwargs", {}).get("features_extractor_kwargs") or {}
    return float(kwargs.get("near_range", 0.0))


def graft_parameters(model: Any, params: dict[str, Any] | None) -> int:
    """Load a saved model's policy weights (``params``, the second item of
    ``load_from_zip_file``) into ``model``, whose first layers may read more inputs: their
    extra columns (the last ones) start at zero, so ``model`` computes what the saved one did.
    Every other tensor must match in shape. The optimiser starts fresh (its moments are per
    column). Returns the number of inputs added.

    :raises ValueError: no policy weights, a tensor missing, extra or of another shape, or a
        first layer whose saved input is wider than the model's.
    """
    if not params or "policy" not in params:
        raise ValueError("init: expected a model zip with policy weights, got none")
    source: dict[str, torch.Tensor] = params["policy"]
    target = model.policy.state_dict()
    if set(source) != set(target):
        differ = sorted(set(source) ^ set(target))
        raise ValueError(f"init: expected the same network, got tensors that differ: "
                         f"{differ[:4]}")
    merged: dict[str, torch.Tensor] = {}
    added = 0
    for key, mine in target.items():
        theirs = source[key]
        if theirs.shape == mine.shape:
            merged[key] = theirs.to(mine.dtype)
        elif (key in FIRST_LAYERS and theirs.dim() == 2 and theirs.shape[0] == mine.shape[0]
              and theirs.shape[1] < mine.shape[1]):
            widened = torch.zeros_like(mine)
            widened[:, :theirs.shape[1]] = theirs
            merged[key] = widened
            added = int(mine.shape[1] - theirs.shape[1])
        else:
            raise ValueError(f"init: expected {key} of shape {tuple(mine.shape)} (or a "
                             f"first layer with fewer inputs), got {tuple(theirs.shape)}")
    model.policy.load_state_dict(merged)
    return added
