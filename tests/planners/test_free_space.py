"""Free-space motion evidence (agents/planners/free_space.py) and what the diff robot's IAPF does
with it: slow movers on confirmed cells are predicted, static surfaces never are."""

from __future__ import annotations

import math

import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.free_space import FreeSpaceMemory
from agents.planners.iapf import (
    SEEN_MOVING_SCANS,
    IAPFPolicy,
    PredictionParams,
    manoeuvre_rollout,
)
from agents.planners.unicycle import DriveLimits, velocity_window
from tests.planners.helpers import run_episode

BEAMS = 32
MAX_RANGE = 5.0


def _scan(origin: np.ndarray, disks: list[tuple[float, float, float]]
          ) -> tuple[np.ndarray, np.ndarray]:
    """Ranges (n,) and hit points (n, 2) of an ideal 32-beam lidar among ``disks``."""
    angles = 2.0 * math.pi * np.arange(BEAMS) / BEAMS
    directions = np.column_stack((np.cos(angles), np.sin(angles)))
    ranges = np.full(BEAMS, MAX_RANGE)
    for cx, cy, r in disks:
        rel = np.array((cx, cy)) - origin
        along = directions @ rel
        miss = float(rel @ rel) - along ** 2
        inside = (miss <= r * r) & (along > 0.0)
        hit = along - np.sqrt(np.maximum(r * r - miss, 0.0))
        ranges = np.where(inside & (hit < ranges), hit, ranges)
    return ranges, origin[None, :] + ranges[:, None] * directions


def _hits(ranges: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points[ranges < MAX_RANGE]


@pytest.mark.parametrize("offset", [0.6, 1.0, 1.5, 2.2])
def test_a_static_disk_passed_by_a_driving_robot_is_never_seen_through(offset: float) -> None:
    memory = FreeSpaceMemory()
    disks = [(6.0, 10.0 + offset, 0.35), (7.0, 10.0 - offset, 0.5)]
    for step in range(60):  # 1 m/s past both disks, 0.1 s a scan
        origin = np.array((3.0 + 0.1 * step, 10.0))
        ranges, points = _scan(origin, disks)
        hits = _hits(ranges, points)
        assert not memory.seen_through(hits).any(), step
        memory.push(origin, 0.0, ranges)


def test_a_disk_walking_into_space_seen_empty_is_seen_through() -> None:
    memory = FreeSpaceMemory()
    origin = np.array((5.0, 10.0))  # the robot stands; a 0.3 m/s disk walks toward its side
    flagged = []
    for step in range(20):
        disk = (6.5, 12.5 - 0.03 * step, 0.5)
        ranges, points = _scan(origin, [disk])
        flagged.append(bool(memory.seen_through(_hits(ranges, points)).any()))
        memory.push(origin, 0.0, ranges)
    assert not flagged[0]  # no earlier scan: no evidence
    assert sum(flagged) >= SEEN_MOVING_SCANS  # enough to call it a mover


def test_an_occluded_beam_is_no_evidence() -> None:
    memory = FreeSpaceMemory()
    origin = np.array((5.0, 10.0))
    blocker = (6.0, 10.0, 0.5)
    ranges, _ = _scan(origin, [blocker])
    memory.push(origin, 0.0, ranges)
    # a return behind the blocker, where the old beams ended short: not seen through
    assert not memory.seen_through(np.array([[7.2, 10.0]])).any()
    # one in the open, with both beams around it running to the maximum range: seen through
    assert memory.seen_through(np.array([[5.0, 11.5]])).all()


def test_only_the_last_scans_are_kept_and_bad_input_is_named() -> None:
    memory = FreeSpaceMemory(scans=3)
    for step in range(5):
        memory.push(np.array((float(step), 0.0)), 0.0, np.full(BEAMS, MAX_RANGE))
    assert len(memory) == 3
    memory.reset()
    assert len(memory) == 0 and not memory.seen_through(np.zeros((2, 2))).any()
    with pytest.raises(ValueError, match="scans"):
        FreeSpaceMemory(scans=0)
    with pytest.raises(ValueError, match="beyond"):
        FreeSpaceMemory(beyond=float("nan"))
    memory.push(np.zeros(2), 0.0, np.full(BEAMS, MAX_RANGE))
    with pytest.raises(ValueError, match="32 beams, got 16"):
        memory.push(np.zeros(2), 0.0, np.full(16, MAX_RANGE))
    assert len(memory) == 1  # the refused scan left nothing behind


def test_manoeuvres_stay_in_the_window_and_the_limits_and_reach_their_heading() -> None:
    limits = DriveLimits()
    dt = 0.1
    targets = np.array([[1.0, math.pi / 2], [1.0, -math.pi], [-0.3, 0.0], [0.0, 1.0],
                        [0.5, 0.0]])
    for speed, turn in ((0.0, 0.0), (0.9, -1.2), (-0.2, 0.5)):
        paths, first = manoeuvre_rollout(2.0, 3.0, 0.4, speed, turn, targets, limits, dt, 40)
        v_low, v_high, w_low, w_high = velocity_window(speed, turn, limits, dt)
        assert np.all((first[:, 0] >= v_low - 1e-12) & (first[:, 0] <= v_high + 1e-12))
        assert np.all((first[:, 1] >= w_low - 1e-12) & (first[:, 1] <= w_high + 1e-12))
        steps = np.diff(np.concatenate((np.full((len(targets), 1, 2), (2.0, 3.0)), paths),
                                       axis=1), axis=1)
        assert np.hypot(steps[..., 0], steps[..., 1]).max() <= limits.max_forward_speed * dt \
            + 1e-12
    # from rest, a forward manoeuvre a quarter turn left ends heading (and going) that way
    paths, _ = manoeuvre_rollout(0.0, 0.0, 0.0, 0.0, 0.0, targets[:1], limits, dt, 40)
    last = paths[0, -1] - paths[0, -6]
    assert math.atan2(last[1], last[0]) == pytest.approx(math.pi / 2, abs=0.05)
    assert np.hypot(*last) == pytest.approx(5 * dt * limits.max_forward_speed, rel=0.02)


def _slow_crosser(x: float, y: float, angle: float, speed: float) -> dict[str, object]:
    return {"name": "slow-crosser", "size": [25.0, 20.0], "robot_radius": 0.2,
            "start": [3.0, 10.0], "goal": [20.0, 10.0], "kinematics": "diff",
            "obstacles": [{"center": [x, y], "radius": 0.5, "known": False,
                           "velocity": [speed * math.cos(angle), speed * math.sin(angle)]}]}


# a 0.5 m mover walking slowly and obliquely into the diff robot's way: its returns stay on
# cells the map confirms, and the tracker cannot tell its speed from a static surface's; the
# planner before the free-space evidence ran into 12 of 72 such crossers, these among them
@pytest.mark.parametrize(("x", "y", "angle", "speed"), [
    (8.0, 11.6, -1.25, 0.35), (9.0, 11.6, -1.57, 0.35), (9.0, 12.0, -2.36, 0.35),
    (10.0, 11.2, -1.25, 0.25), (10.0, 11.6, -1.57, 0.35), (10.0, 12.0, -1.25, 0.35)])
def test_the_diff_robot_gives_way_to_a_slow_oblique_mover(x: float, y: float, angle: float,
                                                          speed: float) -> None:
    policy = IAPFPolicy()
    episode = run_episode(policy, "IAPF-Nav-Diff-v0",
                          scenario=_slow_crosser(x, y, angle, speed), max_steps=600)
    assert episode.success and not episode.collision
    # the free-space evidence flagged the mover (a flagged track stays for the episode)
    assert policy._moving_tracks


def test_static_unknown_goods_are_never_flagged_as_moving() -> None:
    for seed in range(3):
        policy = IAPFPolicy()
        run_episode(policy, "IAPF-Nav-Unknown-Diff-v0", seed=seed, max_steps=400)
        assert policy._moving_tracks == {}, seed


def _inside_a_movers_disk(behind_wall: bool) -> tuple[float, float]:
    """The (v, w) the predictive step takes for a robot at rest, facing +x, already inside the
    grown disk of a mover 0.6 m ahead closing at 0.3 m/s, the field asking straight on;
    with a wall 0.25 m behind it when ``behind_wall``."""
    from agents.planners.iapf import PredictionParams, avoid_predicted_drive
    from agents.planners.policy import Perception
    from agents.planners.tracking import TrackedObject
    from agents.planners.unicycle import DriveCommand

    position = np.array((5.0, 5.0))
    perception = Perception(position, np.zeros(2), np.full(BEAMS, MAX_RANGE),
                            np.zeros((BEAMS, 2)), heading=0.0, speed=0.0, turn_rate=0.0)
    mover = TrackedObject(nearest=np.array((5.6, 5.0)), distance=0.6, radial_speed=-0.3,
                          beams=[0], age=10, direction=np.array((1.0, 0.0)),
                          track_velocity=np.array((-0.3, 0.0)), velocity_std=0.0,
                          center=np.array((6.0, 5.0)), track_id=1)
    static = (np.array([[4.55, y, 0.0] for y in np.linspace(4.0, 6.0, 21)])
              if behind_wall else np.empty((0, 3)))
    drive = avoid_predicted_drive(perception, DriveCommand(0.1, 0.0), [mover], static,
                                  np.array((25.0, 20.0)), 0.2, DriveLimits(), 0.1,
                                  PredictionParams(), desired=np.array((1.0, 0.0)))
    return drive.speed, drive.turn_rate


def test_inside_a_movers_disk_the_robot_takes_a_manoeuvre_that_leaves_it() -> None:
    """Every manoeuvre meets the mover at once (the same time-to-collision penalty): how deep
    each goes into its disk tells them apart, so the robot does not drive on into it."""
    speed, _ = _inside_a_movers_disk(behind_wall=False)
    assert speed < 0.0  # backs off (its first step: the window's reverse edge)


def test_the_static_world_keeps_the_robot_from_backing_into_a_wall() -> None:
    """The same, with a wall 0.25 m behind: backing off would go inside the static margin and
    on into the wall (the margin's shortfall is paid for, a touching manoeuvre left out while
    another is not), so the robot turns instead; without the static terms it backs off."""
    speed, turn = _inside_a_movers_disk(behind_wall=True)
    assert speed >= 0.0 and abs(turn) > 0.0


def _head_on_drive(params: PredictionParams) -> tuple[float, float]:
    """The (v, w) the diff robot's predictive step takes at 0.5 m/s, facing +x, for a mover
    2 m ahead coming head-on at 1.5 m/s, the field asking straight on."""
    from agents.planners.iapf import avoid_predicted_drive
    from agents.planners.policy import Perception
    from agents.planners.tracking import TrackedObject
    from agents.planners.unicycle import DriveCommand

    perception = Perception(np.array((5.0, 5.0)), np.zeros(2), np.full(BEAMS, MAX_RANGE),
                            np.zeros((BEAMS, 2)), heading=0.0, speed=0.5, turn_rate=0.0)
    mover = TrackedObject(nearest=np.array((7.0, 5.0)), distance=2.0, radial_speed=-1.5,
                          beams=[0], age=10, direction=np.array((1.0, 0.0)),
                          track_velocity=np.array((-1.5, 0.0)), velocity_std=0.0,
                          center=np.array((7.4, 5.0)), track_id=1)
    drive = avoid_predicted_drive(perception, DriveCommand(0.6, 0.0), [mover],
                                  np.empty((0, 3)), np.array((25.0, 20.0)), 0.2,
                                  DriveLimits(), 0.1, params,
                                  desired=np.array((1.0, 0.0)))
    return drive.speed, drive.turn_rate


def test_the_diff_step_weighs_contacts_by_its_own_weight() -> None:
    """The diff robot's manoeuvres keep their 0.5 m / ttc (``drive_ttc_weight``) when the
    holonomic step's ``ttc_weight`` changes (issue 21's 2 m): the same (v, w) at any
    ``ttc_weight``, another with another ``drive_ttc_weight``."""
    default = _head_on_drive(PredictionParams())
    for weight in (0.5, 8.0):
        assert _head_on_drive(PredictionParams(ttc_weight=weight)) == default
    assert (_head_on_drive(PredictionParams(drive_ttc_weight=0.0))
            != _head_on_drive(PredictionParams(drive_ttc_weight=5.0)))
