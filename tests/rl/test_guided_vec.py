"""The batched guided adapter (:mod:`agents.rl.guided_vec`) gives the per-env loop's bits."""

from __future__ import annotations

import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.global_layer import GlobalLayerParams
from agents.rl.config import PPOConfig
from agents.rl.envs import make_vec_env
from agents.rl.guided import _distance_to_path
from agents.rl.guided_vec import PathSegments, VecGuidedObservation

MIXTURE = (("IAPF-Nav-v0", 1.0), ("IAPF-Nav-Trap-v0", 1.0), ("IAPF-Nav-Dynamic-v0", 1.0),
           ("IAPF-Nav-Clutter-v0", 1.0))
TINY = PPOConfig(n_steps=128, batch_size=128, n_epochs=2, guided=True)


def _adapter(venv: object) -> VecGuidedObservation:
    while not isinstance(venv, VecGuidedObservation):
        venv = venv.venv  # type: ignore[attr-defined]
    return venv


@pytest.mark.parametrize(("config", "params"), [
    (TINY, None),
    (TINY.replace(residual=True), GlobalLayerParams(lookahead=1.0)),
    (TINY.replace(shield=True), None),
    (TINY.replace(residual=True, shield=True), None)],
    ids=["plain", "residual", "shield", "residual+shield"])
def test_batched_adapter_equals_the_per_env_loop_bit_for_bit(
        config: PPOConfig, params: GlobalLayerParams | None) -> None:
    """Observations (guide entries included), rewards, episode ends and terminal observations
    of the batched adapter equal the per-env reference's exactly, over episode ends, replans
    and movers (the actions it sends are then the same too: the envs are deterministic)."""
    batched = make_vec_env(MIXTURE, 8, seed=3, vec_env="native", config=config,
                           guide_params=params)
    reference = make_vec_env(MIXTURE, 8, seed=3, vec_env="native", config=config,
                             guide_params=params)
    assert _adapter(batched).batched
    _adapter(reference).batched = False
    assert batched.reset().tobytes() == reference.reset().tobytes()
    rng = np.random.default_rng(1)
    ended = replans = 0
    for step in range(400):
        actions = rng.uniform(-1, 1, size=(8, 2)).astype(np.float32)
        mine, theirs = batched.step(actions), reference.step(actions)
        assert mine[0].tobytes() == theirs[0].tobytes(), f"step {step}"
        assert mine[1].tobytes() == theirs[1].tobytes(), f"step {step}"
        np.testing.assert_array_equal(mine[2], theirs[2], err_msg=f"step {step}")
        for index in np.flatnonzero(mine[2]):
            assert (mine[3][index]["terminal_observation"].tobytes()
                    == theirs[3][index]["terminal_observation"].tobytes())
            ended += 1
    for a, b in zip(_adapter(batched).guides, _adapter(reference).guides, strict=True):
        assert a._step == b._step
        assert len(a.layer.plans) == len(b.layer.plans)
        assert a.perception is not None and b.perception is not None  # built when read
        for name in ("position", "velocity", "ranges", "beam_directions"):
            assert (getattr(a.perception, name).tobytes()
                    == getattr(b.perception, name).tobytes())
        replans += len(a.layer.replans)
    assert replans >= 1
    assert ended >= 4 or config.shield  # the shield keeps random actions from colliding
    batched.close()
    reference.close()


def test_path_segments_give_each_distance_to_path_bit_for_bit() -> None:
    """All envs' distances at once equal ``_distance_to_path`` for each, across paths of one
    to many segments, repeated points (zero-length segments) and changing paths."""
    rng = np.random.default_rng(0)
    segments = PathSegments(12)
    paths = [np.cumsum(rng.normal(size=(int(rng.integers(2, 30)), 2)), axis=0)
             for _ in range(12)]
    for trial in range(200):
        if trial % 7 == 0:  # a replan: a new path object for some envs
            for index in rng.choice(12, size=3, replace=False).tolist():
                path = np.cumsum(rng.normal(size=(int(rng.integers(2, 30)), 2)), axis=0)
                if rng.random() < 0.3:
                    path[1] = path[0]
                paths[index] = path
        indices = sorted(rng.choice(12, size=int(rng.integers(1, 13)), replace=False).tolist())
        positions = rng.normal(scale=5.0, size=(len(indices), 2))
        got = segments.distances(indices, [paths[i] for i in indices], positions)
        want = np.array([_distance_to_path(positions[k], paths[i])
                         for k, i in enumerate(indices)])
        assert got.tobytes() == want.tobytes(), f"trial {trial}"
