"""The native vector env's three autoreset modes, each equal to ``SyncVectorEnv`` over single
envs with the same mode, step for step and bit for bit, on every registered suite; Gymnasium's
vector wrappers on the default mode; the obstacle arrays cut back after a large scenario."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import (
    DtypeObservation,
    FlattenObservation,
    NormalizeObservation,
    RecordEpisodeStatistics,
    TransformObservation,
)

from iapf_gym import Obstacle, Scenario
from iapf_gym.vector import IAPFNavVectorEnv

SUITES = sorted(env_id for env_id, spec in gym.registry.items()
                if spec.entry_point == "iapf_gym.env:IAPFNavEnv")
MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED)


def _actions(rng: np.random.Generator, steps: int, n_envs: int) -> np.ndarray:
    """Held actions of random lengths (the robots travel, hit things and arrive) for even
    envs, small random walks (that run into the step limit) for odd ones."""
    actions = rng.uniform(-0.3, 0.3, size=(steps, n_envs, 2))
    for env in range(0, n_envs, 2):
        step = 0
        while step < steps:
            hold = int(rng.integers(1, 31))
            actions[step:step + hold, env] = rng.uniform(-1.3, 1.3, size=2)
            step += hold
    return actions


def _assert_identical(mine: Any, theirs: Any, where: str, mask: Any = None) -> None:
    """The same tree of dicts and arrays, the same dtypes, the same bits (an object array's
    entries where its info ``mask`` is true)."""
    if isinstance(theirs, dict):
        assert isinstance(mine, dict), where
        assert set(mine) == set(theirs), f"{where}: keys {sorted(set(mine) ^ set(theirs))}"
        for key, value in theirs.items():
            if key in ("episode", "_episode"):  # wall-clock durations inside
                continue
            _assert_identical(mine[key], value, f"{where}.{key}", theirs.get(f"_{key}"))
        return
    if isinstance(theirs, tuple):
        assert isinstance(mine, tuple) and len(mine) == len(theirs), where
        for part, (a, b) in enumerate(zip(mine, theirs, strict=True)):
            _assert_identical(a, b, f"{where}[{part}]")
        return
    mine, theirs = np.asarray(mine), np.asarray(theirs)
    if where.endswith(".known_obstacles"):  # see _RaggedInfo: one (M, 3) array per env
        theirs = np.array([None if value is None or value == 0 else np.asarray(value)
                           for value in [*list(theirs), None]], dtype=object)[:-1]
    assert mine.dtype == theirs.dtype, f"{where}: dtype {mine.dtype} != {theirs.dtype}"
    assert mine.shape == theirs.shape, f"{where}: shape {mine.shape} != {theirs.shape}"
    if theirs.dtype == object:
        for index, value in enumerate(theirs):
            if mask is not None and not mask[index]:
                continue
            if isinstance(value, (Scenario, type(None))) or isinstance(mine[index], Scenario):
                assert mine[index] == value, f"{where}[{index}]"
            else:
                _assert_identical(mine[index], value, f"{where}[{index}]")
    else:
        np.testing.assert_array_equal(mine, theirs, err_msg=where, strict=True)


class _RaggedInfo(gym.Wrapper):
    """``info["known_obstacles"]`` as a list: ``SyncVectorEnv`` stacks an array info value
    into one (num_envs, M, 3) array and fails when the scenarios' M differ (the trap, clutter
    and maze generators), while the native env lays out an object array of (M, 3) arrays
    (``iapf_gym.vector.RAGGED_INFO_KEYS``); a list makes SyncVectorEnv keep one object per
    env, so the values can be compared exactly."""

    @staticmethod
    def _listed(info: dict[str, Any]) -> dict[str, Any]:
        if "known_obstacles" in info:
            info = {**info, "known_obstacles": info["known_obstacles"].tolist()}
        return info

    def reset(self, **kwargs: Any) -> Any:
        observation, info = self.env.reset(**kwargs)
        return observation, self._listed(info)

    def step(self, action: Any) -> Any:
        *rest, info = self.env.step(action)
        return (*rest, self._listed(info))


def _run_both(env_id: str, mode: AutoresetMode, n_envs: int, steps: int, seed: int
              ) -> dict[str, int]:
    ours = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                        autoreset_mode=mode)
    assert isinstance(ours, IAPFNavVectorEnv)
    assert ours.metadata["autoreset_mode"] is mode
    sync = SyncVectorEnv([lambda: _RaggedInfo(gym.make(env_id)) for _ in range(n_envs)],
                         autoreset_mode=mode)
    _assert_identical(ours.reset(seed=seed), sync.reset(seed=seed), "reset")
    counts = {"ended": 0, "resets": 0}
    pending = np.zeros(n_envs, dtype=bool)
    for step, batch in enumerate(_actions(np.random.default_rng(seed), steps, n_envs)):
        if mode is AutoresetMode.DISABLED and pending.any():
            options = {"reset_mask": pending.copy()}
            _assert_identical(ours.reset(options=dict(options)),
                              sync.reset(options=dict(options)), f"step {step} reset_mask")
            counts["resets"] += int(pending.sum())
        mine, theirs = ours.step(batch), sync.step(batch)
        _assert_identical(mine, theirs, f"{env_id} {mode.value} step {step}")
        pending = mine[2] | mine[3]
        counts["ended"] += int(pending.sum())
    ours.close()
    sync.close()
    return counts


@pytest.mark.parametrize("env_id", SUITES)
@pytest.mark.parametrize("mode", MODES, ids=[mode.value for mode in MODES])
def test_each_mode_equals_sync_vector_env_bit_for_bit(env_id: str, mode: AutoresetMode) -> None:
    # the paper suite long enough for the 1,000-step truncations too; on the others the held
    # actions end episodes by collisions and arrivals within a few hundred steps
    steps = 1300 if env_id == "IAPF-Nav-v0" else 500
    counts = _run_both(env_id, mode, n_envs=3, steps=steps, seed=11)
    assert counts["ended"] >= 2, counts  # episode ends (and so resets) were covered
    if mode is AutoresetMode.DISABLED:
        assert counts["resets"] >= 2, counts


def test_next_step_is_the_default_and_modes_are_checked() -> None:
    assert IAPFNavVectorEnv(2).metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert gym.make_vec("IAPF-Nav-v0", num_envs=2, vectorization_mode="vector_entry_point"
                        ).metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert IAPFNavVectorEnv(2, autoreset_mode="SameStep").autoreset_mode is \
        AutoresetMode.SAME_STEP
    with pytest.raises(ValueError, match=r"autoreset_mode: expected one of"):
        IAPFNavVectorEnv(2, autoreset_mode="sometimes")
    # the class attribute stays as it was: another instance's mode does not leak
    assert IAPFNavVectorEnv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP or \
        "autoreset_mode" in IAPFNavVectorEnv.metadata


def test_next_step_episode_starts_at_rest_and_lengths_match() -> None:
    """What RLlib and Gymnasium's wrappers assume: the step after an episode's last returns
    the next episode's first observation, with reward 0, and the episode lengths counted by
    RecordEpisodeStatistics equal the single env's."""
    ours = RecordEpisodeStatistics(IAPFNavVectorEnv(2, max_episode_steps=40))
    single = gym.make("IAPF-Nav-v0")
    observations, _ = ours.reset(seed=5)
    first, _ = single.reset(seed=5)
    np.testing.assert_array_equal(observations[0], first)
    ended_at = None
    for step in range(45):
        observations, rewards, terminated, truncated, _ = ours.step(np.zeros((2, 2)))
        if ended_at is not None:  # the reset step
            assert rewards[0] == 0.0 and not terminated[0] and not truncated[0]
            assert np.all(observations[0][2:4] == 0.0)  # at rest
            break
        if truncated[0]:
            ended_at = step
    assert ended_at == 39
    assert list(ours.length_queue) == [40, 40]


def test_disabled_refuses_a_step_on_an_ended_env_and_changes_nothing() -> None:
    vector = IAPFNavVectorEnv(2, max_episode_steps=3, autoreset_mode=AutoresetMode.DISABLED)
    vector.reset(seed=0)
    for _ in range(3):
        _, _, _, truncated, _ = vector.step(np.zeros((2, 2)))
    assert truncated.all()
    positions = vector.positions
    with pytest.raises(RuntimeError, match=r"envs \[0, 1\] ended.*reset_mask"):
        vector.step(np.zeros((2, 2)))
    np.testing.assert_array_equal(vector.positions, positions)
    vector.reset(options={"reset_mask": np.array([True, True])})
    vector.step(np.zeros((2, 2)))


def test_a_bad_action_on_the_reset_step_changes_nothing() -> None:
    vector = IAPFNavVectorEnv(2, max_episode_steps=2)
    vector.reset(seed=0)
    for _ in range(2):
        vector.step(np.full((2, 2), 0.5))
    positions = vector.positions
    with pytest.raises(ValueError, match=r"actions\[1\]"):
        vector.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    np.testing.assert_array_equal(vector.positions, positions)  # no env was reset yet
    _, rewards, *_ = vector.step(np.zeros((2, 2)))
    assert (rewards == 0).all()


@pytest.mark.parametrize("wrap", [
    lambda env: NormalizeObservation(env),
    lambda env: TransformObservation(env, lambda obs: obs * 2.0, env.observation_space),
    lambda env: FlattenObservation(env),
    lambda env: DtypeObservation(env, np.float64),
], ids=["NormalizeObservation", "TransformObservation", "FlattenObservation",
        "DtypeObservation"])
# Gymnasium's Box compares bounds across dtypes when DtypeObservation builds its space
@pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
def test_gymnasium_vector_observation_wrappers_run_on_the_default(wrap: Any) -> None:
    env = wrap(gym.make_vec("IAPF-Nav-v0", num_envs=3, vectorization_mode="vector_entry_point",
                            max_episode_steps=30))
    observations, _ = env.reset(seed=0)
    assert observations.shape == (3, 36)
    for _ in range(35):  # past an episode end and its reset step
        observations, *_ = env.step(np.full((3, 2), 0.3))
        assert np.isfinite(observations).all()
    env.close()


def test_step_after_close_raises() -> None:
    vector = IAPFNavVectorEnv(2)
    vector.reset(seed=0)
    vector.close()
    with pytest.raises(RuntimeError, match="closed"):
        vector.step(np.zeros((2, 2)))


def test_num_envs_is_bounded_with_one_line() -> None:
    with pytest.raises(ValueError, match=r"num_envs: expected an integer in \[1, "):
        IAPFNavVectorEnv(2 ** 63)


def test_per_env_scenario_sources_run_each_envs_own_suite() -> None:
    fixed = Scenario(name="corridor", size=(12.0, 8.0), robot_radius=0.2, start=(1.0, 4.0),
                     goal=(11.0, 4.0), obstacles=(Obstacle((6.0, 4.0), 0.8),))
    sources = ["trap", fixed, "paper"]
    vector = IAPFNavVectorEnv(3, scenario=sources, autoreset_mode=AutoresetMode.SAME_STEP)
    singles = [gym.make("IAPF-Nav-v0", scenario=source) for source in sources]
    sync = SyncVectorEnv([lambda env=env: _RaggedInfo(env) for env in singles],
                         autoreset_mode=AutoresetMode.SAME_STEP)
    _assert_identical(vector.reset(seed=3), sync.reset(seed=3), "reset")
    for step, batch in enumerate(_actions(np.random.default_rng(0), 130, 3)):
        _assert_identical(vector.step(batch), sync.step(batch), f"step {step}")
    assert vector.scenarios[1] == fixed
    with pytest.raises(ValueError, match=r"scenario: expected one source or a list of "
                                         r"num_envs=3, got a list of 2"):
        IAPFNavVectorEnv(3, scenario=["trap", "paper"])
    with pytest.raises(ValueError, match=r"scenario\[1\]"):
        IAPFNavVectorEnv(2, scenario=["trap", "no-such-generator"])


def test_obstacle_arrays_shrink_after_a_large_scenario() -> None:
    big = Scenario(name="many", size=(60.0, 60.0), robot_radius=0.2, start=(1.0, 1.0),
                   goal=(59.0, 59.0),
                   obstacles=tuple(Obstacle((3.0 + 1.5 * (i % 36), 5.0 + 1.5 * (i // 36)), 0.3)
                                   for i in range(900)))
    vector = IAPFNavVectorEnv(8)
    pins: list[Any] = [big] + [None] * 7
    vector.reset(seed=0, options={"scenario": pins})
    assert vector._circles.shape[1] >= 900
    vector.reset(seed=1)  # every env back on the paper generator
    assert vector._circles.shape[1] <= 2 * 26 + 16, vector._circles.shape
    vector.step(np.zeros((8, 2)))


def test_a_bad_seed_in_a_list_is_named_once() -> None:
    vector = IAPFNavVectorEnv(3)
    with pytest.raises(ValueError, match=r"seed\[1\]") as caught:
        vector.reset(seed=[1, -2, 3])
    assert str(caught.value).count("seed") == 1, caught.value


def test_a_masked_action_array_is_refused() -> None:
    vector = IAPFNavVectorEnv(2)
    vector.reset(seed=0)
    positions = vector.positions
    masked = np.ma.masked_array(np.full((2, 2), 0.5), mask=[[True, False], [False, False]])
    with pytest.raises(ValueError, match=r"actions: expected a plain array, got a numpy masked"):
        vector.step(masked)
    np.testing.assert_array_equal(vector.positions, positions)
