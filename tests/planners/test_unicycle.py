"""The differential-drive pieces without the env: the controller, regulated pure pursuit, the
diff-drive DWA and the (v, w) safety filter, driven on an exact unicycle model with the env's
rate limits."""

from __future__ import annotations

import itertools
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import iapf_gym  # noqa: F401  (registers the envs)
from agents.planners.apf import APFPolicy
from agents.planners.astar import AStarPolicy
from agents.planners.following import PathFollower
from agents.planners.iapf import IAPFPolicy
from agents.planners.policy import EpisodeInfo, ScriptedPolicy, decode_observation, explained_by_map
from agents.planners.unicycle import (
    DriveCommand,
    DriveLimits,
    DWAUnicycleParams,
    RegulatedPurePursuit,
    UnicycleController,
    _gaps,
    arc_guard,
    arc_rollout,
    braking_rollout,
    drive_action,
    dwa_unicycle_choose,
    free_distance_ahead,
    guard_scan,
    resolve_guard_backend,
    stopping_turn_rate,
    unicycle_window,
    velocity_window,
    wrap_angle,
)

LIMITS = DriveLimits()
DT = 0.1
TOLERANCE = 1e-9


def unicycle_step(pose: np.ndarray, applied: np.ndarray, command: DriveCommand,
                  limits: DriveLimits = LIMITS, dt: float = DT
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The env's drive as the interface states it: clip to the limits, rate-limit around the
    applied (v, w), then move along the exact arc for one step."""
    v = min(max(command.speed, -limits.max_reverse_speed), limits.max_forward_speed)
    w = min(max(command.turn_rate, -limits.max_turn_rate), limits.max_turn_rate)
    v = min(max(v, applied[0] - limits.max_linear_accel * dt),
            applied[0] + limits.max_linear_accel * dt)
    w = min(max(w, applied[1] - limits.max_angular_accel * dt),
            applied[1] + limits.max_angular_accel * dt)
    positions, headings = arc_rollout(float(pose[0]), float(pose[1]), float(pose[2]),
                                      np.array([[v, w]]), np.array([dt]))
    return (np.array((positions[0, 0, 0], positions[0, 0, 1], headings[0, 0])),
            np.array((v, w)))


def in_window(command: DriveCommand, applied: np.ndarray) -> bool:
    v_low, v_high, w_low, w_high = velocity_window(float(applied[0]), float(applied[1]),
                                                   LIMITS, DT)
    return (v_low - TOLERANCE <= command.speed <= v_high + TOLERANCE
            and w_low - TOLERANCE <= command.turn_rate <= w_high + TOLERANCE)


# -- limits, window, action ---------------------------------------------------------------------
def test_limits_refuse_unknown_keys_and_bad_values() -> None:
    with pytest.raises(ValueError, match="unknown"):
        DriveLimits.from_mapping({"max_forward_speed": 1.0, "max_speed": 2.0})
    with pytest.raises(ValueError, match="max_turn_rate: expected a positive"):
        DriveLimits(max_turn_rate=0.0)
    limits = DriveLimits.from_mapping({"max_forward_speed": 0.5, "max_angular_accel": 2.0})
    assert limits.max_forward_speed == 0.5 and limits.max_turn_rate == 1.5


def test_drive_action_is_the_command_over_the_limits() -> None:
    assert np.allclose(drive_action(DriveCommand(0.5, -0.75), LIMITS), [0.5, -0.5])
    assert np.allclose(drive_action(DriveCommand(-0.15, 0.0), LIMITS), [-0.5, 0.0])
    assert np.allclose(drive_action(DriveCommand(3.0, 9.0), LIMITS), [1.0, 1.0])
    assert np.allclose(drive_action(DriveCommand(math.nan, 1.0), LIMITS), [0.0, 0.0])


def test_the_window_is_one_step_of_acceleration_inside_the_limits() -> None:
    assert velocity_window(0.0, 0.0, LIMITS, DT) == pytest.approx((-0.1, 0.1, -0.3, 0.3))
    assert velocity_window(0.95, 1.4, LIMITS, DT) == pytest.approx((0.85, 1.0, 1.1, 1.5))


def test_stopping_turn_rate_brakes_within_the_error_exactly() -> None:
    for error in (0.01, 0.3, 1.0, 2.5):
        rate = stopping_turn_rate(error, LIMITS.max_angular_accel, DT)
        turned, w = 0.0, rate
        while w > 0.0:
            turned += w * DT
            w -= LIMITS.max_angular_accel * DT
        assert turned <= error + 1e-9
        assert turned >= error - rate * DT - 1e-9  # the bound is not loose by a whole step


# -- the controller -----------------------------------------------------------------------------
def test_the_controller_never_leaves_the_window_or_the_limits() -> None:
    controller = UnicycleController(LIMITS, DT)
    rng = np.random.default_rng(0)
    for _ in range(2000):
        applied = np.array((rng.uniform(-0.3, 1.0), rng.uniform(-1.5, 1.5)))
        force = rng.normal(size=2) * rng.choice((0.01, 1.0, 5.0))
        command = controller.command(force, rng.uniform(-math.pi, math.pi), applied[0],
                                     applied[1])
        assert in_window(command, applied)
        assert -LIMITS.max_reverse_speed <= command.speed <= LIMITS.max_forward_speed
        assert abs(command.turn_rate) <= LIMITS.max_turn_rate


@pytest.mark.parametrize("angle", [0.4, 1.2, -0.8, -2.0])
def test_the_controller_turns_toward_the_force(angle: float) -> None:
    controller = UnicycleController(LIMITS, DT)
    command = controller.command(np.array((math.cos(angle), math.sin(angle))), 0.0, 0.5, 0.0)
    assert command.turn_rate * angle > 0.0
    # slower as the force points away: v <= |f| cos(e), never reverse
    assert 0.0 <= command.speed <= max(0.0, math.cos(angle)) + 1e-9 or \
        command.speed == pytest.approx(0.4)  # the window's floor from 0.5 m/s


def test_a_force_behind_turns_in_place_without_dithering() -> None:
    controller = UnicycleController(LIMITS, DT)
    pose, applied = np.zeros(3), np.zeros(2)
    force = np.array((-1.0, 1e-6))  # straight behind, a hair to the left
    signs = []
    while abs(wrap_angle(math.pi - float(pose[2]))) > math.pi / 2:
        command = controller.command(force, float(pose[2]), applied[0], applied[1])
        assert command.speed == 0.0  # while the force is behind: no way forward
        pose, applied = unicycle_step(pose, applied, command)
        signs.append(math.copysign(1.0, command.turn_rate) if command.turn_rate else 0.0)
        assert len(signs) < 20
    assert np.hypot(pose[0], pose[1]) < 1e-12  # turned in place
    assert len({s for s in signs if s}) == 1  # one sense throughout


@pytest.mark.parametrize("target", [0.5, math.pi / 2, -2.5])
def test_the_controller_brakes_the_turn_without_overshoot(target: float) -> None:
    controller = UnicycleController(LIMITS, DT)
    pose, applied = np.zeros(3), np.zeros(2)
    force = 1e-2 * np.array((math.cos(target), math.sin(target)))  # v ~ 0: a pure turn
    errors = []
    for _ in range(60):
        command = controller.command(force, float(pose[2]), applied[0], applied[1])
        assert in_window(command, applied)
        pose, applied = unicycle_step(pose, applied, command)
        errors.append(wrap_angle(target - float(pose[2])))
    errors_array = np.array(errors)
    # never past the target: the error keeps its sign (up to a rounding hair)
    assert np.all(errors_array * math.copysign(1.0, target) >= -1e-3)
    assert abs(errors_array[-1]) < 1e-3
    assert abs(applied[1]) < 1e-6


def test_the_controller_drives_along_a_force_at_full_speed() -> None:
    controller = UnicycleController(LIMITS, DT)
    pose, applied = np.zeros(3), np.zeros(2)
    for _ in range(15):
        pose, applied = unicycle_step(pose, applied, controller.command(
            np.array((1.0, 0.0)), float(pose[2]), applied[0], applied[1]))
    assert applied[0] == pytest.approx(1.0) and abs(applied[1]) < 1e-12
    assert abs(pose[1]) < 1e-12


# -- regulated pure pursuit -----------------------------------------------------------------------
def _track(path: np.ndarray, pose: np.ndarray, steps: int) -> tuple[np.ndarray, list[float]]:
    tracker = RegulatedPurePursuit(LIMITS, DT)
    follower = PathFollower(path)
    applied = np.zeros(2)
    poses = [pose.copy()]
    for _ in range(steps):
        command = tracker.command(follower, pose[:2], float(pose[2]), applied[0], applied[1])
        assert in_window(command, applied)
        pose, applied = unicycle_step(pose, applied, command)
        poses.append(pose.copy())
        if np.hypot(*(pose[:2] - path[-1])) < 0.1:
            break
    trail = np.array(poses)
    return trail, [_distance_to_path(point, path) for point in trail[:, :2]]


def _distance_to_path(point: np.ndarray, path: np.ndarray) -> float:
    best = math.inf
    for a, b in itertools.pairwise(path):
        t = np.clip(np.dot(point - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        best = min(best, float(np.hypot(*(point - (a + t * (b - a))))))
    return best


def test_pure_pursuit_follows_a_straight_path_from_an_offset_start() -> None:
    path = np.array([[0.0, 0.0], [8.0, 0.0]])
    trail, errors = _track(path, np.array((0.0, 0.3, 0.0)), 200)
    assert np.hypot(*(trail[-1, :2] - path[-1])) < 0.1
    assert max(errors) <= 0.3 + 1e-9 and max(errors[40:]) < 0.05


def test_pure_pursuit_takes_an_l_corner_within_tolerance() -> None:
    path = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 5.0]])
    trail, errors = _track(path, np.array((0.0, 0.0, 0.0)), 300)
    assert np.hypot(*(trail[-1, :2] - path[-1])) < 0.1
    assert max(errors) < 0.25


def test_pure_pursuit_turns_in_place_when_the_path_is_behind() -> None:
    path = np.array([[0.0, 0.0], [-5.0, 0.0]])
    tracker = RegulatedPurePursuit(LIMITS, DT)
    command = tracker.command(PathFollower(path), np.zeros(2), 0.0, 0.0, 0.0)
    assert command.speed == 0.0 and abs(command.turn_rate) > 0.0


def test_pure_pursuit_slows_near_obstacles() -> None:
    path = np.array([[0.0, 0.0], [8.0, 0.0]])
    tracker = RegulatedPurePursuit(LIMITS, DT)
    free = tracker.command(PathFollower(path), np.zeros(2), 0.0, 0.6, 0.0)
    near = tracker.command(PathFollower(path), np.zeros(2), 0.0, 0.6, 0.0, clearance=0.1)
    assert near.speed < free.speed


# -- DWA in (v, w) --------------------------------------------------------------------------------
def test_the_dwa_window_respects_the_limits() -> None:
    rng = np.random.default_rng(1)
    for _ in range(200):
        applied = np.array((rng.uniform(0.0, 1.0), rng.uniform(-1.5, 1.5)))
        candidates = unicycle_window(applied[0], applied[1], LIMITS, DT, 7, 15)
        for v, w in candidates:
            assert in_window(DriveCommand(float(v), float(w)), applied)
            assert v >= 0.0


def test_dwa_picks_only_admissible_velocities_in_front_of_a_wall() -> None:
    # a wall of returns 0.9 m ahead across the robot's way, the target beyond it
    wall = np.column_stack((np.full(41, 1.1), np.linspace(-2.0, 2.0, 41)))
    params = DWAUnicycleParams(obstacle_speed=0.0)
    pose, applied = np.zeros(3), np.array((1.0, 0.0))
    for _ in range(30):
        choice = dwa_unicycle_choose(pose[:2], float(pose[2]), applied[0], applied[1],
                                     np.array((5.0, 0.0)), wall - pose[None, :2] * 0.0,
                                     np.empty((0, 2)), 0.2, LIMITS, DT, params)
        assert in_window(choice.command, applied)
        if choice.admissible.any():
            assert choice.admissible[choice.index]
            speed = choice.command.speed
            assert choice.distance[choice.index] >= speed * DT + speed ** 2 / 2.0 - 1e-9
        pose, applied = unicycle_step(pose, applied, choice.command)
    # it never reached the wall's surface
    assert pose[0] < 1.1 - 0.2


def test_dwa_heads_for_the_target_in_the_open() -> None:
    choice = dwa_unicycle_choose(np.zeros(2), 0.0, 0.5, 0.0, np.array((2.0, 2.0)),
                                 np.empty((0, 2)), np.empty((0, 2)), 0.2, LIMITS, DT,
                                 DWAUnicycleParams())
    assert choice.command.turn_rate > 0.0 and choice.command.speed > 0.0


# -- the (v, w) safety filter ---------------------------------------------------------------------
def test_arc_guard_passes_a_safe_command_and_brakes_before_a_wall() -> None:
    circles = np.column_stack((np.full(21, 1.5), np.linspace(-1.0, 1.0, 21), np.zeros(21)))
    far = arc_guard(np.zeros(2), 0.0, DriveCommand(1.0, 0.0), 1.0, 0.0, circles[:, :] + [
        [5.0, 0.0, 0.0]], None, 0.2, LIMITS, DT)
    assert far == DriveCommand(1.0, 0.0)
    pose, applied = np.zeros(3), np.array((1.0, 0.0))
    for _ in range(40):
        command = arc_guard(pose[:2], float(pose[2]), DriveCommand(1.0, 0.0), applied[0],
                            applied[1], circles, None, 0.2, LIMITS, DT)
        assert in_window(command, applied)
        pose, applied = unicycle_step(pose, applied, command)
        gap = float(np.min(np.hypot(circles[:, 0] - pose[0], circles[:, 1] - pose[1]))) - 0.2
        assert gap >= 0.03 - 0.02  # the margin, give or take the rollout's sampling


def test_braking_rollout_stops_within_the_braking_distance() -> None:
    paths = braking_rollout(0.0, 0.0, 0.0, np.array([[1.0, 0.0]]), LIMITS, DT)
    assert paths[0, -1, 0] == pytest.approx(1.0 * DT + 0.5, abs=0.03)
    assert abs(paths[0, -1, 1]) < 1e-12


def _guard_case(rng: np.random.Generator) -> tuple[Any, ...]:
    """A random scan round a robot near some returns, sensed points and known circles."""
    position = rng.uniform((1.0, 1.0), (4.0, 4.0))
    count = 36
    angles = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
    ranges = np.where(rng.random(count) < 0.6, rng.uniform(0.22, 1.5, count), 10.0)
    points = position + ranges[:, None] * np.column_stack((np.cos(angles), np.sin(angles)))
    may_move = rng.random(count) < 0.3
    remembered = position + rng.uniform(-1.2, 1.2, (int(rng.integers(0, 6)), 2))
    known = np.column_stack((rng.uniform(0.0, 5.0, (3, 2)), rng.uniform(0.1, 0.5, 3)))
    speed, turn_rate = float(rng.uniform(-0.3, 1.0)), float(rng.uniform(-1.5, 1.5))
    command = DriveCommand(float(rng.uniform(-0.3, 1.0)), float(rng.uniform(-1.5, 1.5)))
    return (position, float(rng.uniform(-math.pi, math.pi)), command, speed, turn_rate, points,
            ranges, 10.0, may_move, remembered if len(remembered) else None, known,
            np.array((5.0, 5.0)), 0.2, LIMITS, DT, 0.03, 0.5)


def test_guard_scan_numba_gives_the_numpy_command() -> None:
    pytest.importorskip("numba")
    rng = np.random.default_rng(0)
    changed = 0
    for _ in range(300):
        case = _guard_case(rng)
        pure = guard_scan(*case, backend="numpy")
        assert guard_scan(*case, backend="numba") == pure
        changed += pure != case[2]
    assert changed > 30  # the cases reach the filter's choice, not only its early exit


def test_arc_guard_keeps_the_static_margin_when_a_worst_case_mover_leaves_no_room() -> None:
    # at 0.9 m/s between a known circle ahead right and a return ahead left that may move
    # (grown 0.5 m/s): no command keeps the margin from the grown return, and the one farthest
    # from it (the old last resort) turns right to 9 mm of the known circle. The static world
    # is certain: the guard must keep its 3 cm margin from it
    circles = np.array([[0.7, 0.35, 0.0], [0.8, -0.6, 0.5]])
    growth = np.array([0.5, 0.0])
    v_low, _, w_low, w_high = velocity_window(0.9, 0.0, LIMITS, DT)
    grid = np.array([(v, w) for v in np.linspace(0.9, v_low, 4) for w in (0.0, w_low, w_high)])
    paths = braking_rollout(0.0, 0.0, 0.0, grid, LIMITS, DT)
    times = 0.05 * np.arange(1, paths.shape[1] + 1)
    grown = _gaps(paths, circles, None, 0.2, growth, times).min(axis=1)
    static = _gaps(paths, circles, None, 0.2).min(axis=1)
    assert (grown < 0.03).all()  # no room against the grown return
    assert static[int(np.argmax(grown))] < 0.03  # the farthest from it breaks the margin
    command = arc_guard(np.zeros(2), 0.0, DriveCommand(0.9, 0.0), 0.9, 0.0, circles, None,
                        0.2, LIMITS, DT, 0.03, growth)
    chosen = braking_rollout(0.0, 0.0, 0.0, np.array([[command.speed, command.turn_rate]]),
                             LIMITS, DT)
    assert float(_gaps(chosen, circles[1:], None, 0.2).min()) >= 0.03
    # the scan's filter, numpy and compiled, makes the same choice with the return as a scan's
    # (may move) and the circle as the known map's, in the middle of a large world
    pytest.importorskip("numba")
    centre = np.array((25.0, 25.0))
    case = (centre, 0.0, DriveCommand(0.9, 0.0), 0.9, 0.0, centre + circles[:1, :2],
            np.array([math.hypot(0.7, 0.35)]), 10.0, np.array([True]), None,
            circles[1:] + np.array((25.0, 25.0, 0.0)), np.array((50.0, 50.0)), 0.2, LIMITS,
            DT, 0.03, 0.5)
    assert guard_scan(*case, backend="numpy") == command
    assert guard_scan(*case, backend="numba") == command


def test_free_distance_and_decoding_numba_give_the_numpy_numbers() -> None:
    pytest.importorskip("numba")
    rng = np.random.default_rng(1)
    angles = np.linspace(0.0, 2.0 * math.pi, 36, endpoint=False)
    local = np.column_stack((np.cos(angles), np.sin(angles)))
    for _ in range(50):
        ranges = np.where(rng.random(36) < 0.5, rng.uniform(0.2, 3.0, 36), 10.0)
        assert (free_distance_ahead(ranges, local, 10.0, 0.2, 0.02, backend="numba")
                == free_distance_ahead(ranges, local, 10.0, 0.2, 0.02, backend="numpy"))


def test_compiled_kernel_drives_the_same_actions_as_the_numpy_path(
        monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("numba")
    import agents.planners.unicycle as unicycle

    def actions() -> list[bytes]:
        env = gym.make("IAPF-Nav-Maze-v0", kinematics="diff")
        try:
            observation, info = env.reset(seed=3)
            policy = IAPFPolicy()
            policy.reset(info)
            taken = []
            for _ in range(150):
                action, _ = policy.predict(observation)
                taken.append(action.tobytes())
                observation, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
            return taken
        finally:
            env.close()

    compiled = actions()
    monkeypatch.setattr(unicycle, "_kernel", lambda: None)
    assert unicycle.compiled_kernel() is None
    assert actions() == compiled
    assert len(set(compiled)) > 20


def test_guard_backend_names_are_checked() -> None:
    with pytest.raises(ValueError, match="backend"):
        resolve_guard_backend("fortran")
    assert resolve_guard_backend("numpy") == "numpy"


# -- with the env ---------------------------------------------------------------------------------
def _drive(policy: ScriptedPolicy, env_id: str, seed: int, steps: int = 2000
           ) -> tuple[dict[str, Any], int]:
    """Run an episode checking every step that the env applied exactly the (v, w) the policy
    asked for (nothing beyond the limits or the window) and that its decoded pose is the
    env's."""
    env = gym.make(env_id)
    try:
        observation, info = env.reset(seed=seed)
        policy.reset(info)
        for step in range(steps):
            perception = decode_observation(policy.episode, observation)  # type: ignore[arg-type]
            assert np.allclose(perception.position, info["position"], atol=1e-4)
            assert abs(wrap_angle(perception.heading - info["heading"])) < 1e-5
            action, _ = policy.predict(observation)
            drive = policy.last_drive
            assert drive is not None
            observation, _, terminated, truncated, info = env.step(action)
            assert np.allclose(info["applied_command"], [drive.speed, drive.turn_rate],
                               atol=1e-5)
            if terminated or truncated:
                return info, step + 1
    finally:
        env.close()
    return info, steps


def test_the_diff_observation_decodes_to_the_pose_and_world_frame_beams() -> None:
    env = gym.make("IAPF-Nav-Diff-v0")
    try:
        observation, info = env.reset(seed=1)
        episode = EpisodeInfo.from_info(info)
        assert episode.kinematics == "diff" and episode.drive_limits == DriveLimits()
        assert episode.observation_size == 6 + len(info["lidar_angles"])
        rng = np.random.default_rng(0)
        for _ in range(40):
            perception = decode_observation(episode, observation)
            assert np.allclose(perception.position, info["position"], atol=1e-4)
            assert np.allclose(perception.velocity, info["velocity"], atol=1e-5)
            heading = float(info["heading"])
            assert np.allclose(perception.beam_directions[0],
                               [math.cos(heading), math.sin(heading)], atol=1e-6)
            # every return lies on a wall or a known obstacle (the paper suite knows them all)
            hit = perception.ranges < episode.lidar_max_range * (1 - 1e-6)
            points = perception.position + perception.ranges[hit, None] * \
                perception.beam_directions[hit]
            assert explained_by_map(episode, points, 0.02).all()
            observation, _, terminated, _, info = env.step(
                rng.uniform((0.0, -1.0), (1.0, 1.0)).astype(np.float32))
            if terminated:
                break
    finally:
        env.close()


def test_holonomic_info_decodes_as_before() -> None:
    env = gym.make("IAPF-Nav-v0")
    try:
        observation, info = env.reset(seed=0)
    finally:
        env.close()
    episode = EpisodeInfo.from_info(info)
    assert episode.kinematics == "holonomic" and episode.drive_limits is None
    perception = decode_observation(episode, observation)
    assert perception.beam_directions is episode.beam_directions
    assert perception.heading == 0.0 and perception.turn_rate == 0.0


@pytest.mark.parametrize("seed", range(3))
def test_astar_follows_its_path_with_pure_pursuit_on_the_diff_robot(seed: int) -> None:
    info, _ = _drive(AStarPolicy(), "IAPF-Nav-Diff-v0", seed)
    assert info["is_success"]


@pytest.mark.parametrize("make", [APFPolicy, IAPFPolicy])
def test_field_planners_never_ask_beyond_the_limits(make: type[ScriptedPolicy]) -> None:
    info, steps = _drive(make(), "IAPF-Nav-Diff-v0", 0)
    assert info["is_success"] and steps > 50
