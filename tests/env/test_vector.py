"""IAPFNavVectorEnv: the same episodes as N single envs, Gymnasium's vector conventions, bad
input, pickling and memory."""

from __future__ import annotations

import json
import pickle
import subprocess
import sys
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from iapf_gym import ENV_IDS, Obstacle, Scenario
from iapf_gym.sensors import numba_available
from iapf_gym.vector import IAPFNavVectorEnv

# these tests compare with single envs reset in the step that ends an episode; the other modes
# are compared with SyncVectorEnv in test_autoreset.py
SAME = AutoresetMode.SAME_STEP

TOLERANCE = 1e-9
SCENARIO = Scenario(name="corridor", size=(12.0, 8.0), robot_radius=0.2, start=(1.0, 4.0),
                    goal=(11.0, 4.0), obstacles=(Obstacle((6.0, 4.0), 0.8),
                                                 Obstacle((6.0, 1.0), 0.4, velocity=(0.0, 0.6))))


def _actions(rng: np.random.Generator, steps: int, n_envs: int) -> np.ndarray:
    """Random actions: envs 0, 2, ... hold each action, drawn from [-1.3, 1.3]^2 so that
    clipping and the speed cap are exercised, for 1-30 steps (they travel, hit things and
    arrive); the others draw a small new one every step (random walks that mostly run into the
    step limit)."""
    actions = rng.uniform(-0.3, 0.3, size=(steps, n_envs, 2)).astype(np.float32)
    for env in range(0, n_envs, 2):
        actions[:, env] = rng.uniform(-1.3, 1.3, size=(steps, 2))
        step = 0
        while step < steps:
            hold = int(rng.integers(1, 31))
            actions[step:step + hold, env] = actions[step, env]
            step += hold
    return actions


def _flat(value: Any, out: list[float], scenarios: list[Any]) -> None:
    """Append every number of an info value (dicts in key order) to ``out``; scenarios and
    texts (``kinematics``) to ``scenarios``, compared exactly."""
    if isinstance(value, dict):
        for key in sorted(value):
            _flat(value[key], out, scenarios)
    elif isinstance(value, (Scenario, str)):
        scenarios.append(value)
    else:
        out.extend(np.asarray(value, dtype=np.float64).ravel().tolist())


def _row(infos: dict[str, Any], index: int) -> dict[str, Any]:
    """Env ``index``'s entries of a batched info (those its masks mark), as a single env's."""
    row: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") or key in ("final_obs", "final_info") or not infos[f"_{key}"][
                index]:
            continue
        row[key] = _row(value, index) if isinstance(value, dict) else value[index]
    return row


def _assert_info_row(infos: dict[str, Any], index: int, single: dict[str, Any], where: str
                     ) -> None:
    """Env ``index``'s entries of the batched ``infos`` are exactly the single env's info."""
    row = _row(infos, index)
    assert set(row) == set(single), f"{where}: keys {sorted(set(row) ^ set(single))} differ"
    assert set(row["reward_terms"]) == set(single["reward_terms"]), where
    mine: list[float] = []
    theirs: list[float] = []
    mine_scenarios: list[Scenario] = []
    their_scenarios: list[Scenario] = []
    _flat(row, mine, mine_scenarios)
    _flat(single, theirs, their_scenarios)
    assert mine_scenarios == their_scenarios, where
    np.testing.assert_allclose(mine, theirs, rtol=0, atol=TOLERANCE, err_msg=where)


def _compare_runs(vector: IAPFNavVectorEnv, singles: list[gym.Env], actions: np.ndarray,
                  seed: int, options: dict[str, Any] | None = None,
                  single_options: list[dict[str, Any] | None] | None = None
                  ) -> dict[str, int]:
    """Step both sides with the same actions; assert every value agrees; count the events."""
    n = vector.num_envs
    observations, infos = vector.reset(seed=seed, options=options)
    for index, env in enumerate(singles):
        extra = {} if single_options is None or single_options[index] is None else {
            "options": single_options[index]}
        observation, info = env.reset(seed=seed + index, **extra)
        np.testing.assert_allclose(observations[index], observation, rtol=0, atol=TOLERANCE)
        _assert_info_row(infos, index, info, f"reset env {index}")
    counts = {"collisions": 0, "successes": 0, "truncations": 0}
    for step, batch in enumerate(actions):
        observations, rewards, terminated, truncated, infos = vector.step(batch)
        assert vector.observation_space.contains(observations)
        for index, env in enumerate(singles):
            where = f"step {step} env {index}"
            observation, reward, single_terminated, single_truncated, info = env.step(
                batch[index])
            assert terminated[index] == single_terminated, where
            assert truncated[index] == single_truncated, where
            assert abs(rewards[index] - reward) <= TOLERANCE, where
            if single_terminated or single_truncated:
                assert infos["_final_obs"][index] and infos["_final_info"][index], where
                np.testing.assert_allclose(infos["final_obs"][index], observation, rtol=0,
                                           atol=TOLERANCE, err_msg=where)
                _assert_info_row(infos["final_info"], index, info, f"{where} final_info")
                counts["collisions"] += bool(info["collision"])
                counts["successes"] += bool(info["is_success"])
                counts["truncations"] += bool(single_truncated)
                observation, info = env.reset()
            elif "_final_obs" in infos:
                assert not infos["_final_obs"][index], where
            np.testing.assert_allclose(observations[index], observation, rtol=0,
                                       atol=TOLERANCE, err_msg=where)
            _assert_info_row(infos, index, info, where)
    assert len(actions) == 0 or observations.shape == (n, *vector.single_observation_space.shape)
    return counts


# every registered suite of this package, so that a new one is covered when it is registered
SUITES = sorted(env_id for env_id, spec in gym.registry.items()
                if spec.entry_point == "iapf_gym.env:IAPFNavEnv")


def test_every_suite_has_the_native_vector_env() -> None:
    assert set(ENV_IDS) <= set(SUITES)
    for env_id in SUITES:
        assert gym.spec(env_id).vector_entry_point == "iapf_gym.vector:IAPFNavVectorEnv"


@pytest.mark.parametrize("env_id", SUITES)
def test_vector_env_runs_the_single_envs_episodes(env_id: str) -> None:
    n_envs, steps, seed = 2, 2000, 7
    vector = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
                          autoreset_mode=SAME)
    assert isinstance(vector, IAPFNavVectorEnv)
    singles = [gym.make(env_id) for _ in range(n_envs)]
    counts = _compare_runs(vector, singles, _actions(np.random.default_rng(1), steps, n_envs),
                           seed)
    # the run covered the ways an episode ends, automatic resets included (random walks run
    # into the 1,000-step limit on the paper-sized maps; the cluttered ones stop them sooner)
    assert counts["collisions"] > 0, counts
    if env_id in ENV_IDS:
        assert counts["truncations"] > 0, counts


def test_fixed_scenario_seed_list_and_pinned_scenarios() -> None:
    vector = IAPFNavVectorEnv(3, scenario=SCENARIO, n_beams=16, max_range=4.0, autoreset_mode=SAME)
    singles = [gym.make("IAPF-Nav-v0", scenario=SCENARIO, n_beams=16, max_range=4.0)
               for _ in range(3)]
    counts = _compare_runs(vector, singles, _actions(np.random.default_rng(2), 300, 3), seed=0)
    assert counts["collisions"] + counts["successes"] > 0
    # per-env pinning: a scenario for env 0, the generator for env 1, a generator name for 2
    vector = IAPFNavVectorEnv(3, scenario="paper", autoreset_mode=SAME)
    singles = [gym.make("IAPF-Nav-v0") for _ in range(3)]
    pins = [SCENARIO, None, "dynamic"]
    _compare_runs(vector, singles, _actions(np.random.default_rng(3), 200, 3), seed=20,
                  options={"scenario": pins},
                  single_options=[None if pin is None else {"scenario": pin} for pin in pins])


def test_seed_list_gives_each_env_its_seed() -> None:
    vector = IAPFNavVectorEnv(3, autoreset_mode=SAME)
    observations, _ = vector.reset(seed=[5, 1, 5])
    assert vector.np_random_seeds == [5, 1, 5]
    np.testing.assert_array_equal(observations[0], observations[2])
    single, _ = gym.make("IAPF-Nav-v0").reset(seed=1)
    np.testing.assert_array_equal(observations[1], single)
    with pytest.raises(ValueError, match=r"seed: expected a list of num_envs=3"):
        vector.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"seed\[1\]"):
        vector.reset(seed=[1, -2, 3])


def test_layout_matches_sync_vector_env_same_step() -> None:
    """Masks, dtypes and values of every info key as Gymnasium's own SAME_STEP vector env
    lays them out, and its RecordEpisodeStatistics wrapper reads them the same."""
    n_envs, steps = 3, 1100
    ours = RecordEpisodeStatistics(IAPFNavVectorEnv(n_envs, autoreset_mode=SAME))
    sync = RecordEpisodeStatistics(SyncVectorEnv(
        [lambda: gym.make("IAPF-Nav-v0") for _ in range(n_envs)],
        autoreset_mode=AutoresetMode.SAME_STEP))
    assert ours.env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    assert ours.single_observation_space == sync.single_observation_space
    assert ours.action_space == sync.action_space
    observations, ours_info = ours.reset(seed=3)
    sync_observations, sync_info = sync.reset(seed=3)
    np.testing.assert_array_equal(observations, sync_observations)
    _assert_same_tree(ours_info, sync_info, "reset")
    ended = 0
    for step, batch in enumerate(_actions(np.random.default_rng(4), steps, n_envs)):
        ours_step = ours.step(batch)
        sync_step = sync.step(batch)
        for mine, theirs in zip(ours_step[:4], sync_step[:4], strict=True):
            np.testing.assert_allclose(mine, theirs, rtol=0, atol=TOLERANCE)
            assert np.asarray(mine).dtype == np.asarray(theirs).dtype
        _assert_same_tree(ours_step[4], sync_step[4], f"step {step}")
        ended += int(np.sum(ours_step[2] | ours_step[3]))
    assert ended >= n_envs  # every env truncated at least once (1,000 steps)
    assert list(ours.length_queue) == list(sync.length_queue)
    np.testing.assert_allclose(list(ours.return_queue), list(sync.return_queue), atol=1e-9)


def _assert_same_tree(mine: dict[str, Any], theirs: dict[str, Any], where: str) -> None:
    assert set(mine) == set(theirs), f"{where}: {sorted(set(mine) ^ set(theirs))}"
    for key, value in theirs.items():
        if key in ("episode", "_episode"):  # wall-clock durations inside
            continue
        if isinstance(value, dict):
            _assert_same_tree(mine[key], value, f"{where}.{key}")
        elif key.startswith("_"):
            np.testing.assert_array_equal(mine[key], value, err_msg=f"{where}.{key}")
        elif value.dtype == object or mine[key].dtype == object:
            mask = theirs[f"_{key}"]
            for index in np.flatnonzero(mask):
                if isinstance(value[index], Scenario):
                    assert mine[key][index] == value[index]
                else:
                    np.testing.assert_array_equal(mine[key][index], value[index])
        else:
            assert mine[key].dtype == value.dtype, f"{where}.{key}"
            np.testing.assert_allclose(mine[key], value, rtol=0, atol=TOLERANCE,
                                       err_msg=f"{where}.{key}")


def _state(vector: IAPFNavVectorEnv) -> bytes:
    return pickle.dumps({key: value for key, value in vector.__dict__.items()
                         if isinstance(value, np.ndarray)})


@pytest.mark.parametrize(("actions", "match"), [
    (np.zeros((3, 2)), r"actions: expected shape \(4, 2\), got \(3, 2\)"),
    (np.zeros(8), r"actions: expected shape \(4, 2\), got \(8,\)"),
    (np.zeros((4, 3)), r"expected shape \(4, 2\)"),
    (np.array([[0, 0], [0, 0], [np.nan, 0], [0, 0]]), r"actions\[2\] \(env 2\): expected finite"),
    (np.array([[0, 0], [np.inf, 0], [0, 0], [0, -np.inf]]), r"actions\[1\] \(env 1\)"),
    (np.zeros((4, 2), dtype=complex), r"expected real numbers, got dtype complex128"),
    (np.full((4, 2), "a"), r"expected real numbers"),
    ([[0, 0], [0, 0], [0], [0, 0]], r"actions: expected 4 x 2 numbers|expected shape"),
])
def test_bad_actions_raise_naming_the_env_and_change_nothing(actions: Any, match: str) -> None:
    vector = IAPFNavVectorEnv(4, autoreset_mode=SAME)
    vector.reset(seed=0)
    good = np.full((4, 2), 0.5)
    for _ in range(5):
        vector.step(good)
    twin = pickle.loads(pickle.dumps(vector))
    before = _state(vector)
    with pytest.raises(ValueError, match=match):
        vector.step(actions)
    assert _state(vector) == before
    np.testing.assert_array_equal(vector.step(good)[0], twin.step(good)[0])


def test_rejected_reset_changes_nothing() -> None:
    vector = IAPFNavVectorEnv(3, autoreset_mode=SAME)
    vector.reset(seed=0)
    vector.step(np.full((3, 2), 0.3))
    before = _state(vector)
    bad = SCENARIO.to_dict() | {"goal": [50.0, 4.0]}
    with pytest.raises(ValueError, match=r"env 1: goal"):
        vector.reset(seed=9, options={"scenario": [None, bad, None]})
    with pytest.raises(ValueError, match=r"options: unknown key\(s\) \['scenery'\]"):
        vector.reset(options={"scenery": 1})
    with pytest.raises(ValueError, match=r"reset_mask"):
        vector.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    assert _state(vector) == before


def test_reset_mask_resets_only_those_envs() -> None:
    vector = IAPFNavVectorEnv(3, autoreset_mode=SAME)
    first, _ = vector.reset(seed=0)
    moved, *_ = vector.step(np.full((3, 2), 0.8))
    observations, infos = vector.reset(seed=[None, 11, None],
                                       options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(observations[[0, 2]], moved[[0, 2]])
    np.testing.assert_array_equal(observations[1], gym.make("IAPF-Nav-v0").reset(seed=11)[0])
    np.testing.assert_array_equal(infos["_scenario"], [False, True, False])
    np.testing.assert_array_equal(vector.elapsed_steps, [1, 0, 1])
    assert not np.array_equal(first[1], moved[1])


def test_pickled_vector_env_continues_identically() -> None:
    vector = IAPFNavVectorEnv(3, scenario="dynamic", autoreset_mode=SAME)
    vector.reset(seed=2)
    actions = _actions(np.random.default_rng(5), 400, 3)
    for batch in actions[:150]:
        vector.step(batch)
    copy = pickle.loads(pickle.dumps(vector))
    for batch in actions[150:]:
        mine, theirs = vector.step(batch), copy.step(batch)
        for a, b in zip(mine[:4], theirs[:4], strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(mine[4]["position"], theirs[4]["position"])


@pytest.mark.skipif(not numba_available(), reason="the numba backend needs the fast extra")
def test_numpy_and_numba_lidar_backends_give_the_same_episodes() -> None:
    runs = []
    for backend in ("numpy", "numba"):
        vector = IAPFNavVectorEnv(4, scenario="dynamic", lidar_backend=backend, autoreset_mode=SAME)
        assert vector.lidar.backend == backend
        observations, _ = vector.reset(seed=4)
        record = [observations]
        for batch in _actions(np.random.default_rng(6), 300, 4):
            record.append(vector.step(batch)[0])
        runs.append(np.stack(record))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_arguments_are_checked_like_the_single_env() -> None:
    with pytest.raises(ValueError, match=r"num_envs"):
        IAPFNavVectorEnv(0, autoreset_mode=SAME)
    with pytest.raises(ValueError, match=r"n_beams"):
        IAPFNavVectorEnv(2, n_beams=0, autoreset_mode=SAME)
    with pytest.raises(ValueError, match=r"render_mode"):
        IAPFNavVectorEnv(2, render_mode="human", autoreset_mode=SAME)
    with pytest.raises(ValueError, match=r"backend"):
        IAPFNavVectorEnv(2, lidar_backend="cuda", autoreset_mode=SAME)
    with pytest.raises(RuntimeError, match=r"reset"):
        IAPFNavVectorEnv(2, autoreset_mode=SAME).step(np.zeros((2, 2)))


def test_extra_step_limit_truncates_like_a_time_limit() -> None:
    vector = gym.make_vec("IAPF-Nav-v0", num_envs=2, vectorization_mode="vector_entry_point",
                          max_episode_steps=5)
    _, infos = vector.reset(seed=0)
    np.testing.assert_array_equal(infos["max_episode_steps"], [5, 5])
    for _ in range(4):
        assert not vector.step(np.zeros((2, 2)))[3].any()
    assert vector.step(np.zeros((2, 2)))[3].all()


def test_render_gives_one_frame_per_env() -> None:
    vector = IAPFNavVectorEnv(2, render_mode="rgb_array", autoreset_mode=SAME)
    vector.reset(seed=0)
    frames = vector.render()
    assert frames is not None and len(frames) == 2
    assert frames[0].ndim == 3 and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[1])
    vector.close()


def test_256_envs_stay_under_1_gib_resident() -> None:
    code = (
        "import json, resource, numpy as np, iapf_gym\n"
        "from iapf_gym.vector import IAPFNavVectorEnv\n"
        "env = IAPFNavVectorEnv(256)\n"
        "env.reset(seed=0)\n"
        "rng = np.random.default_rng(0)\n"
        "for _ in range(300):\n"
        "    env.step(rng.uniform(-1, 1, (256, 2)))\n"
        "print(json.dumps({'maxrss_kib': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True, timeout=300)
    resident = json.loads(result.stdout.strip().splitlines()[-1])["maxrss_kib"] * 1024
    assert resident < 2**30, f"{resident / 2**20:.0f} MiB"
