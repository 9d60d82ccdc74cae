"""The lidar tracker (:mod:`agents.planners.tracking`): from the env's scans alone, a mover's
velocity estimate converges, a static obstacle reads as static, tracks survive a scan without
a return and new objects start unmeasured; its predictions per return feed the planners."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.global_layer import GlobalLayer
from agents.planners.policy import EpisodeInfo, decode_observation
from agents.planners.tracking import ObjectTracker, TrackedObject, return_motion


def _mover_scenario(velocity: tuple[float, float], center: tuple[float, float]
                    ) -> dict[str, object]:
    """An empty room, the robot standing at (5, 5), one unknown mover of radius 0.3 m."""
    return {"name": "mover", "size": [20.0, 12.0], "robot_radius": 0.2, "start": [5.0, 5.0],
            "goal": [18.0, 10.0],
            "obstacles": [{"center": list(center), "radius": 0.3, "known": False,
                           "velocity": list(velocity)}]}


def _track(scenario: dict[str, object], steps: int) -> list[list[TrackedObject]]:
    """The robot stands still; each step's scan goes through the global layer's
    classification (the known map explains nothing here) and the tracker."""
    env = gym.make("IAPF-Nav-v0")
    try:
        observation, info = env.reset(seed=0, options={"scenario": scenario})
        episode = EpisodeInfo.from_info(info)
        layer = GlobalLayer()
        layer.reset(episode)
        tracker = ObjectTracker(episode.dt)
        history = []
        for step in range(steps):
            perception = decode_observation(episode, observation)
            out = layer.update(perception.position, perception.ranges, step,
                               perception.beam_directions)
            history.append(tracker.update(perception.position, out.points, perception.ranges,
                                          out.unexplained))
            observation, *_ = env.step(np.zeros(2, dtype=np.float32))
    finally:
        env.close()
    return history


@pytest.mark.parametrize(("velocity", "center"), [((0.0, 1.0), (7.0, 2.5)),
                                                  ((-0.8, 0.0), (8.5, 6.0)),
                                                  ((0.6, -0.6), (3.0, 8.0))])
def test_a_movers_velocity_converges_from_lidar_points_alone(
        velocity: tuple[float, float], center: tuple[float, float]) -> None:
    """Crossing, approaching and diagonal movers at 0.85-1 m/s: after 15 scans the filter's
    velocity is within 0.25 m/s of the truth (the range-rate estimate alone, the tracker's
    before, saw only the part along the line of sight)."""
    history = _track(_mover_scenario(velocity, center), 25)
    truth = np.array(velocity)
    errors = []
    identities = {obj.track_id for objects in history[15:] for obj in objects}
    assert len(identities) == 1  # one track all along (the objects it spans may be two)
    for objects in history[15:]:
        assert objects
        obj = objects[0]
        assert obj.age >= 10  # (a far mover may fall between two beams for a scan)
        errors.append(float(np.hypot(*(obj.velocity - truth))))
    assert float(np.median(errors)) < 0.25, errors
    assert max(errors) < 0.4, errors
    # the uncertainty shrinks as scans come in
    first_seen = next(objects for objects in history if objects)
    assert history[-1][0].velocity_std < 0.5 * first_seen[0].velocity_std


def test_a_static_obstacle_reads_as_static() -> None:
    scenario = {"name": "still", "size": [20.0, 12.0], "robot_radius": 0.2,
                "start": [5.0, 5.0], "goal": [18.0, 10.0],
                "obstacles": [{"center": [7.0, 6.0], "radius": 0.5, "known": False}]}
    history = _track(scenario, 20)
    obj = history[-1][0]
    assert obj.full_speed < 0.1
    assert abs(obj.radial_speed) < 0.05


def test_a_track_coasts_over_a_missed_scan_and_keeps_its_velocity() -> None:
    """A synthetic point mover at 1 m/s along x, absent from one scan: the track is the same
    after it and its estimate is kept."""
    tracker = ObjectTracker(0.1)
    robot = np.array([0.0, 0.0])
    points = np.array([[3.0, 0.0], [0.0, 5.0]])  # the second beam: no return
    ranges = np.array([3.0, 5.0])
    identity = None
    for step in range(20):
        x = 3.0 + 0.1 * step
        if step == 12:  # between two beams for one scan
            objects = tracker.update(robot, points, ranges, np.array([False, False]))
            assert objects == []
            assert len(tracker.coasting) == 1
            continue
        scan = np.array([[x, 0.0], [0.0, 5.0]])
        objects = tracker.update(robot, scan, np.array([x, 5.0]), np.array([True, False]))
        assert len(objects) == 1
        if identity is None:
            identity = objects[0].track_id
        assert objects[0].track_id == identity
    assert abs(float(objects[0].velocity[0]) - 1.0) < 0.15
    assert abs(float(objects[0].velocity[1])) < 0.1


def test_return_motion_predicts_tracked_returns_and_grows_the_rest() -> None:
    mover = TrackedObject(np.array([2.0, 0.0]), 2.0, -0.5, [0, 1], 5, np.array([1.0, 0.0]),
                          np.array([-0.5, 0.3]), 0.2)
    still = TrackedObject(np.array([0.0, 2.0]), 2.0, 0.0, [2], 5, np.array([0.0, 1.0]),
                          np.array([0.3, 0.0]), 0.2)
    young = TrackedObject(np.array([-2.0, 0.0]), 2.0, 0.0, [3], 1, np.array([-1.0, 0.0]),
                          np.array([0.9, 0.0]), 0.9)
    confirmed = np.array([False, False, True, False, False])
    velocities, growth, static = return_motion([mover, still, young], 5, confirmed,
                                               untracked_speed=0.5, floor=0.1)
    np.testing.assert_allclose(velocities[0], [-0.5, 0.3])
    np.testing.assert_allclose(velocities[1], [-0.5, 0.3])
    assert growth[0] == pytest.approx(0.2)
    assert static.tolist() == [False, False, True, False, False]
    assert growth[2] == 0.0 and np.all(velocities[2] == 0.0)  # on confirmed cells, slow
    assert growth[3] == 0.5 and np.all(velocities[3] == 0.0)  # not yet measured


def test_bad_parameters_name_the_field() -> None:
    with pytest.raises(ValueError, match="max_missed"):
        ObjectTracker(0.1, max_missed=-1)
    with pytest.raises(ValueError, match="acceleration_std"):
        ObjectTracker(0.1, acceleration_std=math.nan)



def _sweep_groups(points: np.ndarray, unexplained: np.ndarray, join: float
                  ) -> list[list[int]]:
    """The object runs by a sweep over every beam (the tracker's definition, visiting the
    explained beams too): a beam continues its predecessor's run when both are unexplained
    and their hit points lie within ``join``; the sweep starts at the first beam that does
    not continue its predecessor."""
    count = len(unexplained)
    flags = unexplained.tolist()

    def joined(a: int, b: int) -> bool:
        return bool(flags[a] and flags[b]
                    and float(np.sum((points[a] - points[b]) ** 2)) <= join * join)

    start = next((i for i in range(count) if not joined(i - 1, i)), None)
    if start is None:
        return [list(range(count))] if count else []
    groups: list[list[int]] = []
    for step in range(count):
        index = (start + step) % count
        if flags[index]:
            if groups and joined(index - 1, index):
                groups[-1].append(index)
            else:
                groups.append([index])
    return groups


def test_objects_are_the_runs_of_a_sweep_over_every_beam() -> None:
    """The tracker visits only the unexplained beams; its runs (and their order, from the
    lowest beam that starts one) are those of a sweep over all beams, wrap-around included,
    on random scans: sparse and dense flags, every beam unexplained, all joined or cut."""
    rng = np.random.default_rng(7)
    angles = np.linspace(0.0, 2.0 * math.pi, 32, endpoint=False)
    ring = np.column_stack((np.cos(angles), np.sin(angles)))
    # (no body is cut: the runs of these noisy rings fit no circle)
    tracker = ObjectTracker(0.1, join_distance=0.4, fit_tolerance=1.0)
    for trial in range(400):
        share = (0.1, 0.5, 0.9, 1.0)[trial % 4]
        unexplained = rng.random(32) < share
        # a ring of radius 1-3 m: neighbours 0.2-0.6 m apart, some cut by the 0.4 m join
        points = rng.uniform(1.0, 3.0) * ring + rng.normal(0.0, 0.05, (32, 2))
        if trial % 8 == 7:
            points = 0.5 * ring  # every neighbour joined: one object all round
        expected = _sweep_groups(points, unexplained, 0.4)
        assert tracker._groups(points, unexplained) == expected
        objects = tracker.update(np.zeros(2), points, np.hypot(*points.T), unexplained)
        assert [obj.beams for obj in objects] == expected


def _disk_scan(centres: np.ndarray, radius: float, count: int = 32, max_range: float = 5.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact scan of disks of ``radius`` at ``centres`` (K, 2) from the origin:
    hit points, ranges, and which beams hit a disk (the returns the known map does not
    explain), as the env's lidar sees them."""
    angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
    directions = np.column_stack((np.cos(angles), np.sin(angles)))
    ranges = np.full(count, max_range)
    for centre in centres:
        b = directions @ centre
        disc = b * b - (centre @ centre - radius * radius)
        hit = (disc >= 0.0) & (b > 0.0)
        near = np.where(hit, b - np.sqrt(np.where(hit, disc, 0.0)), max_range)
        ranges = np.minimum(ranges, near)
    return ranges[:, None] * directions, ranges, ranges < max_range


@pytest.mark.parametrize("gap", [0.1, 0.2, 0.3])
def test_two_walkers_side_by_side_are_two_tracks(gap: float) -> None:
    """Two walkers of radius 0.3 m whose surfaces are ``gap`` apart (less than the 0.4 m
    join: their returns make one run) walk side by side across the line of sight 1 m away:
    each keeps its own track, centred on it, never one track over both (the merge that
    cost IAPF collisions on Crowd)."""
    tracker = ObjectTracker(0.1)
    velocity = np.array((0.0, 0.6))
    spread = 2.0 * 0.3 + gap
    for step in range(15):
        centres = np.array(((1.0, -0.5 * spread), (1.0, 0.5 * spread))) + 0.1 * step * velocity
        points, ranges, unexplained = _disk_scan(centres, 0.3)
        objects = tracker.update(np.zeros(2), points, ranges, unexplained)
        owners: dict[int, set[int]] = {}
        for obj in objects:
            for beam in obj.beams:
                walker = int(np.argmin(np.hypot(*(centres - points[beam]).T)))
                owners.setdefault(obj.track_id, set()).add(walker)
        assert all(len(walkers) == 1 for walkers in owners.values()), (step, owners)
        assert len(owners) == 2, (step, owners)
        for obj in objects:
            walker = int(np.argmin(np.hypot(*(centres - obj.nearest).T)))
            assert obj.center is not None
            assert float(np.hypot(*(obj.center - centres[walker]))) < 0.15, (step, obj)
            if step >= 10:
                assert float(np.hypot(*(obj.velocity - velocity))) < 0.3, (step, obj)


@pytest.mark.parametrize(("radius", "distance"), [(0.3, 0.5), (0.5, 0.9), (1.0, 1.5)])
def test_one_disk_of_any_size_close_by_stays_one_body(radius: float, distance: float) -> None:
    """A walker, a mover of the paper's radius, a large static obstacle: wide clusters of
    many returns, all on one circle, so never cut."""
    tracker = ObjectTracker(0.1)
    for step in range(5):
        centre = np.array((distance, 0.1 * step))
        points, ranges, unexplained = _disk_scan(centre[None, :], radius)
        assert int(unexplained.sum()) >= 4
        objects = tracker.update(np.zeros(2), points, ranges, unexplained)
        assert len({obj.track_id for obj in objects}) == 1
        assert sorted(beam for obj in objects for beam in obj.beams) == sorted(
            np.flatnonzero(unexplained).tolist())


def test_a_cut_keeps_the_returns_one_circle_explains_together() -> None:
    """Six returns on one disk and a seventh of another body next to the sixth, closer to
    it than the fifth is: cutting before the sixth leaves two sides that fit (five on the
    circle, two returns), but the cut before the seventh keeps all six on their circle."""
    angles = np.radians([-150.0, -125.0, -105.0, -90.0, -75.0, -35.0])
    xs = [*(0.3 * np.cos(angles)).tolist(), 0.3 * math.cos(angles[-1]) + 0.12]
    ys = [*(1.0 + 0.3 * np.sin(angles)).tolist(), 1.0 + 0.3 * math.sin(angles[-1]) + 0.05]
    gaps = np.hypot(np.diff(xs), np.diff(ys))
    assert gaps[-1] < gaps[-2]  # the straggler is nearer than the disk's own neighbour
    starts: set[int] = set()
    ObjectTracker(0.1)._cut(list(range(7)), xs, ys, starts)
    assert starts == {6}


def test_a_noisy_lidar_tracker_does_not_cut_one_body_into_several() -> None:
    """Range noise of 2 cm breaks any circle fit at 2 mm: the exact lidar's tracker cuts one
    large disk into pieces, the tracker for that lidar (3 sigma) keeps it whole."""
    rng = np.random.default_rng(0)
    exact, noisy = ObjectTracker(0.1), ObjectTracker.for_lidar(0.1, range_std=0.02)
    assert noisy.fit_tolerance == pytest.approx(0.06) and exact.fit_tolerance == 0.002
    assert ObjectTracker.for_lidar(0.1).fit_tolerance == 0.002  # exact: the default
    cut = 0
    for step in range(10):
        points, ranges, unexplained = _disk_scan(np.array([[1.5, 0.05 * step]]), 1.0)
        jitter = np.where(unexplained, rng.normal(0.0, 0.02, len(ranges)), 0.0)
        directions = points / ranges[:, None]
        ranges = ranges + jitter
        points = ranges[:, None] * directions
        kept = noisy.update(np.zeros(2), points, ranges, unexplained)
        assert len({obj.track_id for obj in kept}) == 1, step
        cut += len({obj.track_id for obj in exact.update(np.zeros(2), points, ranges,
                                                         unexplained)}) > 1
    assert cut > 0  # the control: noise does break the exact lidar's fit
    with pytest.raises(ValueError, match="range_std"):
        ObjectTracker.for_lidar(0.1, range_std=-1.0)
    ObjectTracker(0.1, fit_tolerance=math.inf)  # inf: cut nothing, allowed
    with pytest.raises(ValueError, match="fit_tolerance"):
        ObjectTracker(0.1, fit_tolerance=math.nan)
