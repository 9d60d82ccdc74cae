"""The ORCA crowd: movers walk between goals, never overlap static obstacles, replay bit for
bit, see the robot only when told to, and their scenarios say everything about them."""

from __future__ import annotations

import dataclasses
import math
import pickle
import sys

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401
from iapf_gym import GENERATORS, Obstacle, Scenario
from iapf_gym.crowd import Crowd, circle_polygon, limit_to_free
from iapf_gym.scenario import CrowdParams
from iapf_gym.world import World, WorldConfig

DT = 0.1  # [s]


def _movers(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    movers = [o for o in scenario.obstacles if o.moving]
    return (np.array([o.center for o in movers], dtype=np.float64),
            np.array([o.velocity for o in movers], dtype=np.float64))


def _walk(scenario: Scenario, steps: int) -> tuple[Crowd, np.ndarray]:
    """The crowd alone, its movers advanced as the world advances kinematic bodies."""
    crowd = Crowd(scenario, DT)
    positions, velocities = _movers(scenario)
    trajectory = [positions]
    for _ in range(steps):
        velocities = crowd.velocities(positions, velocities, np.array(scenario.start),
                                      np.zeros(2))
        positions = positions + velocities * DT
        trajectory.append(positions)
    return crowd, np.array(trajectory)


def _static_gaps(scenario: Scenario, trajectory: np.ndarray) -> np.ndarray:
    """Surface gaps of every mover to every static obstacle at every step, (T, N, M)."""
    static = scenario.obstacle_array(moving=False)
    radii = np.array([o.radius for o in scenario.obstacles if o.moving])
    offset = trajectory[:, :, None, :] - static[None, None, :, :2]
    distance = np.hypot(offset[..., 0], offset[..., 1])
    return distance - static[None, None, :, 2] - radii[None, :, None]


def test_movers_never_overlap_static_obstacles_or_leave_the_world() -> None:
    """12 Crowd maps, 500 steps (50 s) each: 6,000 crowd steps, about 120,000 mover-steps."""
    worst = math.inf
    for seed in range(12):
        scenario = GENERATORS["crowd"](np.random.default_rng(seed))
        crowd, trajectory = _walk(scenario, 500)
        worst = min(worst, float(_static_gaps(scenario, trajectory).min()))
        radii = crowd.radii[None, :]
        assert np.all(trajectory[..., 0] >= radii) and np.all(trajectory[..., 1] >= radii)
        assert np.all(trajectory[..., 0] <= scenario.size[0] - radii)
        assert np.all(trajectory[..., 1] <= scenario.size[1] - radii)
    assert worst > 0.0, f"a mover overlapped a static obstacle by {-worst:.4f} m"


def test_movers_reach_their_goals_and_keep_walking() -> None:
    legs = []
    for seed in range(100, 106):
        scenario = GENERATORS["crowd"](np.random.default_rng(seed))
        crowd, trajectory = _walk(scenario, 800)
        legs.extend(crowd.goal_index.tolist())
        # nobody stands still: every mover covers most of what its speed allows
        travelled = np.hypot(*np.diff(trajectory, axis=0).transpose(2, 0, 1)).sum(axis=0)
        assert np.all(travelled >= 0.7 * crowd.speeds * 800 * DT), f"seed {seed}"
    assert np.mean(legs) >= 2.5  # goals reached in 80 s, on average
    assert min(legs) >= 1


def test_movers_do_not_overlap_static_obstacles_in_the_env() -> None:
    """Through the env with random robot actions (the movers see the robot, so an episode
    lasts): the simulated bodies, not only the crowd model, keep clear."""
    env = gym.make("IAPF-Nav-v0", scenario="crowd_sees_robot")
    rng = np.random.default_rng(0)
    worst = math.inf
    steps = 0
    for seed in range(6):
        env.reset(seed=seed)
        scenario = env.unwrapped.scenario
        static_count = len(scenario.obstacle_array(moving=False))
        for _ in range(250):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 2))
            movers = env.unwrapped.ground_truth_obstacles()[static_count:, :2]
            worst = min(worst, float(_static_gaps(scenario, movers[None])[0].min()))
            steps += 1
            if terminated or truncated:
                break
    env.close()
    assert steps > 500 and worst > 0.0


def test_same_seed_same_crowd_bit_for_bit() -> None:
    runs = []
    for _ in range(2):
        env = gym.make("IAPF-Nav-Crowd-v0")
        env.reset(seed=11)
        frames = [env.unwrapped.ground_truth_obstacles().copy()]
        for _ in range(150):
            _, _, terminated, _, _ = env.step(np.zeros(2, dtype=np.float32))
            frames.append(env.unwrapped.ground_truth_obstacles().copy())
            if terminated:
                break
        env.close()
        runs.append(np.array(frames))
    assert runs[0].shape == runs[1].shape and runs[0].shape[0] > 10
    assert np.array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0][0], runs[0][-1])  # the crowd did move


def test_the_crowd_is_fixed_by_the_scenario_json_alone() -> None:
    scenario = GENERATORS["crowd"](np.random.default_rng(4))
    copy = Scenario.from_json(scenario.to_json())
    first = _walk(scenario, 200)[1]
    second = _walk(copy, 200)[1]
    assert np.array_equal(first, second)


def test_a_pickled_world_resumes_the_crowd_exactly() -> None:
    scenario = GENERATORS["crowd_sees_robot"](np.random.default_rng(2))
    world = World(scenario, WorldConfig())
    for _ in range(40):
        world.step(np.zeros(2))
    clone = pickle.loads(pickle.dumps(world))
    for _ in range(60):
        world.step(np.array((0.3, 0.0)))
        clone.step(np.array((0.3, 0.0)))
    assert np.array_equal(world.obstacles(), clone.obstacles())
    assert np.array_equal(world.position, clone.position)


def _head_on(sees_robot: bool) -> Scenario:
    """One mover walking at a robot that stands still, 5 cm off the robot's centre line (dead
    on, ORCA's answer is symmetric and the mover stops in front of the robot)."""
    mover = Obstacle(center=(4.0, 5.05), radius=0.3, velocity=(0.8, 0.0),
                     goals=((16.0, 5.05), (4.0, 5.05)))
    return Scenario(name="head-on", size=(20.0, 10.0), robot_radius=0.2, start=(10.0, 5.0),
                    goal=(10.0, 8.0), obstacles=(mover,), crowd=CrowdParams(sees_robot=sees_robot))


@pytest.mark.parametrize("sees_robot", [False, True])
def test_movers_yield_to_the_robot_only_when_they_see_it(sees_robot: bool) -> None:
    world = World(_head_on(sees_robot), WorldConfig())
    closest = math.inf
    farthest = 0.0
    for _ in range(250):  # there (to x = 16) and half the way back
        world.step(np.zeros(2))
        closest = min(closest, world.clearance())
        farthest = max(farthest, float(world.moving_obstacles()[0, 0]))
        if world.collided:
            break
    if sees_robot:
        assert not world.collided and closest > 0.0
        assert farthest > 15.0  # it walked on past the robot to its goal
    else:
        assert world.collided  # the default: an invisible robot is walked into


def test_the_guard_stops_a_disk_at_a_circle_and_lets_it_leave() -> None:
    circles = np.array([[5.0, 5.0, 1.0]])
    positions = np.array([[3.0, 5.0], [3.0, 5.0], [8.0, 5.0]])
    velocities = np.array([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0]])
    limited = limit_to_free(positions, velocities, np.full(3, 0.5), circles, (10.0, 10.0), 0.1,
                            margin=0.0)
    # into the circle: stops 0.5 m short (the gap of 0.5 m at 10 m/s for 0.1 s)
    assert limited[0] == pytest.approx([5.0, 0.0])
    assert limited[1] == pytest.approx([-10.0, 0.0])  # away: untouched
    # toward the top wall (at 10 m, 0.5 m radius): it may travel 9.5 - 5 = 4.5 m
    assert limited[2] == pytest.approx([0.0, 10.0])
    fast = limit_to_free(np.array([[8.0, 9.0]]), np.array([[0.0, 10.0]]), np.array([0.5]),
                         circles, (10.0, 10.0), 0.1, margin=0.0)
    assert fast[0] == pytest.approx([0.0, 5.0])


def test_the_rvo_polygon_contains_the_circle() -> None:
    vertices = np.array(circle_polygon((1.0, 2.0), 0.5))
    # every edge's distance from the centre is the radius: the circle is inscribed
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        edge = b - a
        normal = np.array((edge[1], -edge[0])) / np.hypot(*edge)
        assert abs(np.dot(a - (1.0, 2.0), normal)) == pytest.approx(0.5)
    area = 0.5 * np.sum(vertices[:, 0] * np.roll(vertices[:, 1], -1)
                        - np.roll(vertices[:, 0], -1) * vertices[:, 1])
    assert area > 0.0  # counter-clockwise, an obstacle to RVO2


def test_crowd_validation_names_the_field() -> None:
    with pytest.raises(ValueError, match="velocity: expected a non-zero velocity"):
        Obstacle(center=(1.0, 1.0), radius=0.3, goals=((2.0, 2.0),))
    with pytest.raises(ValueError, match=r"obstacles\[0\]\.goals\[1\]"):
        Scenario(name="s", size=(10.0, 10.0), robot_radius=0.2, start=(1.0, 1.0),
                 goal=(9.0, 9.0),
                 obstacles=(Obstacle(center=(5.0, 5.0), radius=0.3, velocity=(0.5, 0.0),
                                     goals=((6.0, 6.0), (10.0, 5.0))),))
    with pytest.raises(ValueError, match=r"crowd\.time_horizon"):
        CrowdParams(time_horizon=0.0)
    with pytest.raises(ValueError, match=r"crowd\.max_neighbors"):
        CrowdParams(max_neighbors=2.5)  # type: ignore[arg-type]
    data = GENERATORS["crowd"](np.random.default_rng(0)).to_dict()
    data["crowd"]["friendly"] = True
    with pytest.raises(ValueError, match=r"crowd: unknown key\(s\) \['friendly'\]"):
        Scenario.from_dict(data)


def test_a_mover_inside_a_static_obstacle_is_refused() -> None:
    scenario = GENERATORS["crowd"](np.random.default_rng(0))
    static = next(o for o in scenario.obstacles if not o.moving)
    mover = next(o for o in scenario.obstacles if o.goals)
    inside = dataclasses.replace(mover, center=static.center)
    with pytest.raises(ValueError, match="expected a crowd mover clear of every static"):
        World(dataclasses.replace(scenario, obstacles=(*scenario.obstacles, inside)),
              WorldConfig())


def test_a_missing_pyrvo_says_which_extra_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrvo", None)  # makes `import pyrvo` fail
    with pytest.raises(ImportError, match=r"pip install 'iapf-gym\[crowd\]'"):
        Crowd(GENERATORS["crowd"](np.random.default_rng(0)), DT)


# -- building RVO2's obstacle set (issue 17: a crowd world built in quadratic time) -----------
def _spread(count: int, side: float, movers: tuple[Obstacle, ...], seed: int = 0) -> Scenario:
    """``count`` static obstacles scattered over a ``side`` x ``side`` world, clear of the
    movers, the start (5, 5) and the goal."""
    rng = np.random.default_rng(seed)
    keep_clear = [(5.0, 5.0), (side - 5.0, side - 5.0), *(m.center for m in movers)]
    obstacles: list[Obstacle] = []
    while len(obstacles) < count:
        center = rng.uniform(2.0, side - 2.0, 2)
        radius = float(rng.uniform(0.3, 1.5))
        if min(math.dist(center, point) for point in keep_clear) > radius + 1.0:
            obstacles.append(Obstacle(center=(float(center[0]), float(center[1])), radius=radius))
    return Scenario(name="spread", size=(side, side), robot_radius=0.2, start=(5.0, 5.0),
                    goal=(side - 5.0, side - 5.0), obstacles=(*obstacles, *movers))


_WALKER = Obstacle(center=(50.0, 50.0), radius=0.3, velocity=(1.0, 0.0),
                   goals=((75.0, 50.0), (50.0, 75.0), (35.0, 35.0)))


@pytest.mark.parametrize("name", ["crowd", "crowd_sees_robot"])
def test_registered_crowds_give_rvo2_every_static_obstacle(name: str) -> None:
    """The registered suites keep exactly the crowd they had: no window below FULL_BUILD_MAX."""
    for seed in range(5):
        scenario = GENERATORS[name](np.random.default_rng(seed))
        crowd = Crowd(scenario, DT)
        assert crowd.window_centers is None
        assert crowd.rvo_obstacle_count == len(scenario.obstacle_array(moving=False))


def test_a_large_world_gives_rvo2_only_the_obstacles_near_its_movers() -> None:
    """One mover among 3,000 static obstacles in a 1,000 m world: RVO2 (whose obstacle build is
    quadratic) gets the few within reach, not all 3,000; the count is the work, not seconds."""
    scenario = _spread(3000, 1000.0, (_WALKER,))
    crowd = Crowd(scenario, DT)
    assert crowd.rvo_obstacle_count < 30
    world = World(scenario, WorldConfig())  # a reset builds the same small set
    assert world._crowd is not None and world._crowd.rvo_obstacle_count == crowd.rvo_obstacle_count


def test_windows_meet_the_obstacles_the_full_set_gives() -> None:
    """Two movers walking through 300 static obstacles for 60 s, windows redrawn as they go: the
    same paths as with every obstacle given to RVO2 (to 1e-4 m: the movers meet the same
    obstacle edges, but RVO2's k-d tree, built over fewer of them, splits some at other points,
    which moves its float32 answers by a rounding that the walk then carries; 2.4e-5 m here),
    and never inside a static obstacle."""
    movers = (_WALKER, Obstacle(center=(50.0, 54.0), radius=0.3, velocity=(-0.8, 0.0),
                                goals=((25.0, 50.0), (65.0, 30.0))))
    scenario = _spread(300, 100.0, movers, seed=1)
    windowed, trajectory = _walk(scenario, 600)
    assert windowed.window_centers is not None
    assert windowed.rvo_obstacle_count < 100  # far fewer than the 300
    import iapf_gym.crowd as crowd_module

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(crowd_module, "FULL_BUILD_MAX", 10**6)
        full, reference = _walk(scenario, 600)
    assert full.window_centers is None and full.rvo_obstacle_count == 300
    assert float(np.abs(trajectory - reference).max()) <= 1e-4
    assert float(_static_gaps(scenario, trajectory).min()) > 0.0
    assert math.dist(trajectory[-1][0], trajectory[0][0]) > 5.0  # the windows were redrawn


def test_a_windowed_crowd_resumes_exactly_and_shares_its_build() -> None:
    scenario = _spread(300, 100.0, (_WALKER,), seed=2)
    world = World(scenario, WorldConfig())
    assert world._crowd is not None
    again = World(scenario, WorldConfig())  # a reset of the same scenario builds nothing
    assert again._crowd is not None and again._crowd._simulator is world._crowd._simulator
    for _ in range(80):
        world.step(np.zeros(2))
    clone = pickle.loads(pickle.dumps(world))
    for _ in range(80):
        world.step(np.zeros(2))
        clone.step(np.zeros(2))
    assert np.array_equal(world.obstacles(), clone.obstacles())
