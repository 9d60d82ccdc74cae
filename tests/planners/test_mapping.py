"""The sensed map from evidence per cell, and the global layer's replanning with hysteresis."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401
from agents.planners.following import PathFollower
from agents.planners.global_layer import GlobalLayer, GlobalLayerParams
from agents.planners.mapping import LidarMapper
from agents.planners.occupancy import GridSpec, OccupancyGrid
from agents.planners.policy import EpisodeInfo
from agents.planners.tracking import ObjectTracker

EMPTY = {"name": "empty", "size": [25.0, 20.0], "robot_radius": 0.2, "start": [3.0, 10.0],
         "goal": [22.0, 10.0], "obstacles": []}


def _info(scenario: dict[str, Any]) -> dict[str, Any]:
    env = gym.make("IAPF-Nav-v0")
    try:
        _, info = env.reset(seed=0, options={"scenario": scenario})
    finally:
        env.close()
    return info


def _mapper() -> tuple[LidarMapper, EpisodeInfo]:
    episode = EpisodeInfo.from_info(_info(EMPTY))
    grid = OccupancyGrid(GridSpec.for_world(episode.world_size), episode.known_obstacles,
                         episode.robot_radius)
    return LidarMapper(grid, episode), episode


def _scan(episode: EpisodeInfo, position: np.ndarray, wall_x: float | None) -> np.ndarray:
    """Ranges of the episode's beams from ``position`` to a wall x = ``wall_x`` (none: no
    return anywhere)."""
    ranges = np.full(len(episode.lidar_angles), episode.lidar_max_range)
    if wall_x is None:
        return ranges
    dx = episode.beam_directions[:, 0]
    with np.errstate(divide="ignore"):
        distance = (wall_x - position[0]) / dx
    hits = (dx > 1e-9) & (distance < episode.lidar_max_range)
    ranges[hits] = distance[hits]
    return ranges


def test_a_fresh_mark_goes_with_the_next_beam_through_it() -> None:
    mapper, episode = _mapper()
    position = np.array([10.0, 10.0])
    _, unexplained, new_cells = mapper.update(position, _scan(episode, position, 11.5))
    assert unexplained.any() and new_cells.size
    assert mapper.grid.sensed_cells.size
    # the obstacle has gone: every beam now passes through where it was
    for _ in range(2):
        mapper.update(position, _scan(episode, position, None))
    assert mapper.grid.sensed_cells.size == 0


def test_a_confirmed_mark_resists_beams_from_afar_and_goes_with_beams_from_close() -> None:
    mapper, episode = _mapper()
    near = np.array([10.0, 10.0])
    for _ in range(3):  # seen in three scans: confirmed
        points, unexplained, _ = mapper.update(near, _scan(episode, near, 11.5))
    cells = mapper.grid.spec.flat_of_points(points[unexplained])
    assert cells.size >= 5 and mapper.confirmed(cells).all()
    assert mapper.resolve_range == pytest.approx(2 * 0.2 / (2 * math.pi / 32))
    # from 3.5 m (beyond resolve_range), beams through the place do not clear it
    far = np.array([8.0, 10.0])
    for _ in range(10):
        mapper.update(far, _scan(episode, far, None))
    assert np.isin(cells, mapper.grid.sensed_cells).all()
    # from 1.5 m they do, after a few scans, where they are within resolve_range
    for _ in range(10):
        mapper.update(near, _scan(episode, near, None))
    centres = mapper.grid.spec.centres_of_flat(cells)
    close = np.hypot(*(centres - near).T) < mapper.resolve_range - 0.1
    kept = np.isin(cells, mapper.grid.sensed_cells)
    assert close.sum() >= 3 and not kept[close].any()
    assert kept[~close].all()


def test_neighbouring_returns_are_joined_into_a_surface() -> None:
    """Two returns 0.5 m apart on a wall seen from 2.5 m: alone they leave a 0.06 m band the
    planner would take for a way through (each is lethal to 0.22 m); joined, the wall between
    them is closed (a robot could not pass between two points that close anyway)."""
    position = np.array([10.0, 10.0])
    closed = []
    for join in (0.0, None):
        mapper, episode = _mapper()
        if join is None:
            assert mapper.join_distance == pytest.approx(0.6)
        else:
            mapper.join_distance = join
        points, unexplained, _ = mapper.update(position, _scan(episode, position, 12.5))
        returns = points[unexplained]
        pair = returns[(returns[:, 1] >= 10.0 - 1e-9) & (returns[:, 1] <= 10.6)]
        assert len(pair) == 2 and 0.45 < np.ptp(pair[:, 1]) < 0.55
        blocked = mapper.grid.blocked_grid()
        row, column = mapper.grid.spec.cell_of(np.array([12.45, pair[:, 1].mean()]))
        closed.append(bool(blocked[row, column]))
    assert closed == [False, True]


def test_the_tracker_tells_a_mover_from_a_static_object_passing_by() -> None:
    """Along the line of sight a static object's speed is zero however the robot moves; a
    mover's is its approach speed."""
    tracker = ObjectTracker(0.1)
    angles = np.linspace(0.0, 2 * math.pi, 32, endpoint=False)
    directions = np.column_stack((np.cos(angles), np.sin(angles)))

    def scan(robot: np.ndarray, centre: np.ndarray, radius: float) -> tuple[np.ndarray, ...]:
        offset = robot - centre
        b = directions @ offset
        c = offset @ offset - radius * radius
        disc = b * b - c
        ranges = np.full(32, 5.0)
        hit = disc >= 0.0
        distance = -b[hit] - np.sqrt(disc[hit])
        ranges[hit] = np.where(distance > 0.0, distance, 5.0)
        points = robot[None, :] + ranges[:, None] * directions
        return points, ranges, ranges < 5.0

    static = np.array([12.0, 11.0])
    for k in range(15):  # the robot drives past a static obstacle at 1 m/s
        robot = np.array([10.0 + 0.1 * k, 10.0])
        objects = tracker.update(robot, *scan(robot, static, 0.5))
    assert len(objects) == 1 and objects[0].age >= 10
    assert abs(objects[0].radial_speed) < 0.1
    tracker.reset()
    for k in range(15):  # a mover closing in at 0.8 m/s on a robot standing still
        robot = np.array([10.0, 10.0])
        mover = np.array([14.0 - 0.08 * k, 10.0])
        objects = tracker.update(robot, *scan(robot, mover, 0.3))
    assert objects[0].radial_speed == pytest.approx(-0.8, abs=0.05)


def _layer() -> tuple[GlobalLayer, EpisodeInfo]:
    scenario = dict(EMPTY, obstacles=[{"center": [12.5, 10.0], "radius": 1.0}])
    episode = EpisodeInfo.from_info(_info(scenario))
    layer = GlobalLayer(GlobalLayerParams())
    layer.reset(episode)
    return layer, episode


def test_a_review_keeps_the_route_unless_a_new_one_is_clearly_cheaper() -> None:
    """Round a lone obstacle the two sides cost the same: a review from the start keeps the
    side in hand. A detour twice as long is dropped for the direct route."""
    layer, episode = _layer()
    assert layer.path is not None
    side = np.sign(layer.path[1, 1] - 10.0)
    # the mirror image of the current route costs the same: kept
    mirrored = layer.path.copy()
    mirrored[:, 1] = 20.0 - mirrored[:, 1]
    layer.path, layer.follower = mirrored, PathFollower(mirrored)
    layer._plan(episode.start, "review", keep_unless_better=True)
    assert layer.plans[-1].reason == "kept_current"
    assert np.sign(layer.path[1, 1] - 10.0) == -side
    # a long detour: the review takes the cheaper route
    detour = np.array([episode.start, [3.0, 18.0], [22.0, 18.0], episode.goal])
    layer.path, layer.follower = detour, PathFollower(detour)
    layer._plan(episode.start, "review", keep_unless_better=True)
    assert layer.plans[-1].reason == "ok"
    assert layer.route_cost(episode.start) < 0.7 * (8.0 + 19.0 + 8.0)


def test_the_global_layer_checks_its_parameters() -> None:
    with pytest.raises(ValueError, match="switch_share: expected a share in"):
        GlobalLayerParams(switch_share=1.0)
    with pytest.raises(ValueError, match="review_interval: expected a positive"):
        GlobalLayerParams(review_interval=0.0)
    with pytest.raises(RuntimeError, match="expected reset"):
        GlobalLayer().update(np.zeros(2), np.ones(32), 0)


def test_a_scan_looked_up_in_the_raster_by_the_caller_gives_the_same_map() -> None:
    """``update(..., scan=(points, unexplained))`` from :meth:`LidarMapper.raster`, as the
    batched guided adapter computes them, leaves the same evidence and returns the same as the
    mapper's own lookup, on a real scenario with unknown obstacles."""
    env = gym.make("IAPF-Nav-Dynamic-v0")
    observation, info = env.reset(seed=4)
    episode = EpisodeInfo.from_info(info)
    spec = GridSpec.for_world(episode.world_size, 0.1)
    mappers = [LidarMapper(OccupancyGrid(spec, episode.known_obstacles, episode.robot_radius),
                           episode) for _ in range(2)]
    rng = np.random.default_rng(0)
    for _ in range(120):
        position = episode.goal - observation[0:2].astype(np.float64) * episode.world_size
        ranges = observation[4:].astype(np.float64) * episode.lidar_max_range
        raster = mappers[1].raster()
        assert raster is not None
        scale, columns, rows, explained = raster
        points = position[None, :] + ranges[:, None] * episode.beam_directions
        scaled = (points * scale).astype(np.intp)
        lookup = (np.minimum(np.maximum(scaled[:, 1], 0), rows - 1) * columns
                  + np.minimum(np.maximum(scaled[:, 0], 0), columns - 1))
        hits = ranges < episode.lidar_max_range * (1.0 - 1e-6)
        own = mappers[0].update(position, ranges)
        given = mappers[1].update(position, ranges, scan=(points, hits & ~explained[lookup]))
        for a, b in zip(own, given, strict=True):
            assert a.tobytes() == b.tobytes()
        assert mappers[0].evidence.tobytes() == mappers[1].evidence.tobytes()
        toward = observation[0:2] / max(float(np.hypot(*observation[0:2])), 1e-9)
        observation, _, terminated, truncated, _ = env.step(toward + rng.normal(0, 0.2, 2))
        if terminated or truncated:
            break
    assert mappers[0].grid.sensed_cells.size > 0
    env.close()


@pytest.mark.parametrize("confirm_evidence", [2.0, 1.7])
def test_the_compiled_bearing_lookup_gives_the_numpy_mask(confirm_evidence: float) -> None:
    pytest.importorskip("numba")
    episode = EpisodeInfo.from_info(_info(EMPTY))
    grid = OccupancyGrid(GridSpec.for_world(episode.world_size), episode.known_obstacles,
                         episode.robot_radius)
    mapper = LidarMapper(grid, episode, confirm_evidence=confirm_evidence)
    rng = np.random.default_rng(3)
    count = len(episode.lidar_angles)
    compared = seen = 0
    for _ in range(60):
        position = rng.uniform((4.0, 4.0), (21.0, 16.0))
        # returns scattered round the robot (fresh, confirmed and between-returns marks)
        ranges = np.where(rng.random(count) < 0.7, rng.uniform(0.3, 4.0, count),
                          episode.lidar_max_range)
        heading = float(rng.uniform(-math.pi, math.pi)) if rng.random() < 0.5 else 0.0
        turned = np.column_stack((np.cos(episode.lidar_angles + heading),
                                  np.sin(episode.lidar_angles + heading)))
        mapper._heading = heading
        if grid.sensed_cells.size:
            compiled = mapper._seen_by_bearing(position, ranges)
            pure = mapper._seen_by_bearing_numpy(position, ranges)
            assert compiled.dtype == pure.dtype and np.array_equal(compiled, pure)
            compared += compiled.size
            seen += int(compiled.sum())
        mapper.update(position, ranges, turned, heading)
    assert compared > 1000 and seen > 50  # the masks were not all empty
