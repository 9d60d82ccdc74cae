"""A* global path + the Dynamic Window Approach as local planner (the ROS navigation stack's
standard pair), on the global layer IAPF uses.

Fox, Burgard and Thrun, "The Dynamic Window Approach to Collision Avoidance", IEEE Robotics &
Automation Magazine 4(1), 1997, adapted from the synchro-drive's ``(v, omega)`` to this
holonomic robot's velocity ``v = (v_x, v_y)``. Its trajectories are then straight lines, the
command held constant over the horizon.

Global layer. :class:`agents.planners.global_layer.GlobalLayer`, the one IAPF is built on: the
known map in an occupancy grid updated from the lidar, A* (eqs. 11-13 of the IAPF paper),
replanning when a sensed obstacle blocks the path or on a stall, and the lookahead point on the
path. Only the local planner differs from IAPF's, so a comparison of the two isolates it.

Local planner, every control step ``dt``, in the paper's terms:

- *Search space* ``V_r = V_s ∩ V_d ∩ V_a``.

  - ``V_s``, the possible velocities: ``|v| <= max_speed``.
  - ``V_d``, the dynamic window: the velocities reachable within one control step under the
    acceleration limit ``a`` (per axis as the paper bounds ``v`` and ``omega`` separately):
    ``|v_i - v_i,0| <= a dt`` for ``i = x, y`` around the measured velocity ``v_0`` (the
    observation's). ``a`` is the robot's published limit when it has one (the env's
    ``max_accel``, a Euclidean bound, divided by sqrt(2) so that the whole square is
    reachable), else the parameter (default 6 m/s^2): the env's holonomic robot changes its
    velocity at once, and the planner does not rely on it. The default was 2 m/s^2 until the
    crowds (issue 21): a 0.2 m/s window could not get out of a 1 m/s mover's way (DenseCrowd
    development seeds 0-39: 29 arrivals and 11 collisions at 2, 39 and 1 at 4, 40 and none
    at 6; Crossing 31 / 9 -> 38 / 2; Maze 39 / 1 -> 40 / 0; paper, Trap, Unknown, Dynamic and
    Crowd 40 / 0 at both). The window is sampled on a ``samples x samples`` grid (default 11 x
    11, 0.12 m/s apart at the defaults), plus the braking command ``v_0 - a dt v_0 / |v_0|``
    (or 0), so that stopping is always a candidate.
  - ``V_a``, the admissible velocities: those on whose trajectory the robot can stop before a
    hit. Each candidate is rolled out over the horizon (default 1.5 s) at the control step's
    times, a (candidates x horizon) array, against the current scan's lidar returns taken as
    points and inflated by the robot radius plus ``hit_margin``; ``dist(v)`` is the distance
    travelled before the first sample that hits (``inf`` if none does, where the paper
    sets a large constant). ``v`` is admissible when ``dist(v) >= |v| dt + |v|^2 / (2 a)``:
    one control step of reaction, then braking at ``a`` (the paper's ``v <= sqrt(2 dist(v)
    a)`` with the reaction step added). A robot already inside the margin counts as a hit
    only getting closer.

- *Objective* ``G(v) = alpha heading(v) + beta clearance(v) + gamma velocity(v)``, maximised
  over ``V_r``, each term in [0, 1]:

  - ``heading(v) = 1 - theta / pi``, ``theta`` the angle between ``v`` and the direction from
    the position after one step, ``p + v dt``, to the global path's lookahead point (the
    paper's ``180 - theta`` for the target direction seen from the predicted pose; a
    holonomic robot's heading is the direction of its velocity; 0 for ``v = 0``);
  - ``clearance(v) = min(dist(v), clearance_cap) / clearance_cap``, the clearance along the
    trajectory: how far the robot goes before it would touch a return (the paper's ``dist``,
    the distance to the closest obstacle on the trajectory, saturated at ``clearance_cap``);
  - ``velocity(v) = |v| / max_speed``.

  The paper's smoothing ``sigma`` is left out: the window is sampled finely enough that the
  best candidate does not jump between steps. When no candidate is admissible (a moving
  obstacle closing in; not a case of the paper's static world), the one whose rollout stays
  free the longest is taken, and among those the one with the largest gap after one step:
  braking in place would only wait for the hit. With no path the robot brakes.

  The paper's ``dist`` is measured along the trajectory on purpose: the smallest gap to the
  returns over the horizon (a "clearance" term some implementations use) also rewards going
  slowly, since a slower rollout ends short of what lies ahead; with it the robot crawled
  toward a goal beside obstacles (``tests/planners/fixtures/goal_near_obstacle.json``: 346
  steps against 181).

One extension (``obstacle_speed``, default 0.5 m/s, 0 turns it off). Fox et al. take the scan
as static over the horizon. Here a return that the known map does not explain (an unknown or a
moving obstacle: the planner cannot tell which) is grown by ``obstacle_speed * t`` at the
rollout's time ``t``, the farthest it could have come toward the robot if it moves at up to
that speed; returns the known map explains stay points. IAPF treats the same returns apart
too (a stronger, longer-reaching repulsion). 0.5 m/s is the fastest obstacle of the dynamic
suite (its movers go 0.2 to 0.5 m/s). Measured on seeds 0-199 (with the window's old 2 m/s^2
acceleration): without it (``obstacle_speed =
0``) DWA collided with a crossing mover in 89 of 200 dynamic episodes, with it in 4, each a
mover running into the robot after it had braked to a stop (the admissible velocities guarantee
that the robot can stop, not that a moving obstacle will). Its price is on the unknown suite: 4
of 200 episodes (none without it) time out where the global path squeezes between a known and
an unknown obstacle with about 0.05 m to spare on each side, which the grown unknown obstacle
closes; the stall replan finds the same path.

Prediction (issue 21; ``predict_movers``, on by default). A fixed worst case cannot tell a
bystander from a crosser at 1.5 m/s: on the crowd suites the robot was hit in three episodes
of four. With prediction the returns are split by the shared tracker
(:class:`agents.planners.tracking.ObjectTracker`, the one IAPF uses, fed the same scans):

- returns of an object tracked over three scans or more that is not static move on at the
  track's filtered velocity along the rollout (:func:`predicted_clearance_profile`), less the
  part of it that takes them away from the robot (``receding_share``: a walker ahead may slow
  down, and the filter lags), grown by ``speed_uncertainty`` velocity standard deviations per
  second (at least ``uncertainty_floor``) and kept ``mover_margin`` farther;
- returns the tracker takes for static (tracked that long, mostly on cells the mapper has
  confirmed, range rate under ``mover_speed``) are points grown by ``settled_speed`` (a crowd's
  walker may stand, then walk on), as the known map's returns are points;
- returns not yet tracked that long grow by ``obstacle_speed`` as before.

A mover does not wait for the robot to stop, so ``V_a`` becomes: the robot can stop before
what stands still, and no predicted mover reaches it within ``mover_time`` (1 s). When nothing
is admissible the candidate whose smallest gap over the next ``mover_time`` is largest is
taken, among those that can stop before what stands still if any can. Chosen on DenseCrowd
seeds 0-19 (development seeds): ``mover_time`` 1.5 s (the horizon) made most of the window
inadmissible and the fallback ran the robot into static obstacles (9 of 20 arrived against
16); a margin of 0.1 m (13 of 20) and a required clear time growing with the candidate's
speed (12 of 20) did worse; a static classification without ``settled_speed`` let slowed
walkers into the robot (8 of 20).

Defaults, and why (units in brackets): ``alpha = 1``, ``beta = 0.3``, ``gamma = 0.3`` weigh
heading first, so that the robot follows the global path: turning 18 degrees off it costs as
much (0.1) as a third of the full clearance bonus; ``clearance_cap = 1 m`` (an obstacle
farther along the trajectory than the braking distance at full speed, 0.18 m (0.35 m at the
old 2 m/s^2), plus a margin
needs no avoidance yet);
``hit_margin = 0.02 m`` is the global layer's lethal tolerance (``CostModel.lethal_tolerance``):
the path and the local planner agree on what touching is, where a larger margin would refuse
passages the path takes; what it must cover is small (between two rollout samples 0.1 m apart
the gap to a return 0.22 m off the line is overestimated by 6 mm, the lidar's chord across a
0.5 m obstacle's surface at that range by under 1 mm, the 5 ms actuation delay is 5 mm at
1 m/s). Only returns within reach of the horizon (its length at the fastest candidate plus the
clearance cap, the robot radius and the margin, and for the returns that may move their
growth) are rolled out against: the rest cannot change a term.

Cost: about 0.17 ms per control step, median over whole episodes of the four suites, global
layer included (``iapf-nav bench planners``, ``dwa_step_ms_median``; IAPF's is 0.08 ms on the
same run).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from agents.planners.global_layer import GlobalLayerParams, GlobalStep, LayeredPolicy
from agents.planners.policy import EpisodeInfo, Perception
from agents.planners.tracking import ObjectTracker, TrackedObject, return_motion
from agents.planners.unicycle import (
    DriveCommand,
    DWAUnicycleChoice,
    DWAUnicycleParams,
    dwa_unicycle_choose,
    velocity_window,
)

DEFAULT_ACCELERATION = 6.0  # a [m/s^2] (issue 21; 2 before: the module docstring)
DEFAULT_HORIZON = 1.5  # [s]


@dataclass(frozen=True)
class DWAParams:
    """Parameters of the local planner (see the module docstring for units and reasons).

    :param acceleration: a, the acceleration limit per axis [m/s^2], when the robot publishes
        none (``info["max_accel"]``: then that over sqrt(2)).
    :param horizon: rollout horizon [s].
    :param samples: grid points per axis of the dynamic window (odd, so ``v_0`` is one).
    :param heading_weight: alpha.
    :param clearance_weight: beta.
    :param speed_weight: gamma.
    :param clearance_cap: gap beyond which clearance counts no more [m].
    :param hit_margin: added to the robot radius when testing for a hit [m].
    :param obstacle_speed: the largest speed assumed of an obstacle the known map does not
        explain [m/s] and the tracker has not yet measured; 0 is the paper's static world.
    :param predict_movers: roll the window out against the tracked movers' predicted
        positions (module docstring); ``False`` grows every unexplained return by
        ``obstacle_speed`` as before.
    :param mover_time: a candidate is admissible only if no predicted mover reaches it
        within this time [s] (the robot cannot stop out of a mover's way).
    :param mover_speed: a tracked object whose returns are mostly on confirmed cells and whose
        range rate is below this is static [m/s].
    :param speed_uncertainty: a predicted return is grown by this many velocity standard
        deviations of its track per second...
    :param uncertainty_floor: ...and at least by this [m/s].
    :param mover_margin: a predicted mover is kept this much farther [m] than ``hit_margin``
        (its speed changes within the horizon).
    :param receding_share: the share of a mover's velocity away from the robot that the
        prediction drops (1: a mover ahead is not trusted to clear the way).
    :param settled_speed: how fast [m/s] a return the tracker takes for static is grown along
        the rollout (a crowd's walker may stand, then walk on).
    """

    acceleration: float = DEFAULT_ACCELERATION  # [m/s^2]
    horizon: float = DEFAULT_HORIZON  # [s]
    samples: int = 11
    heading_weight: float = 1.0
    clearance_weight: float = 0.3
    speed_weight: float = 0.3
    clearance_cap: float = 1.0  # [m]
    hit_margin: float = 0.02  # [m]
    obstacle_speed: float = 0.5  # [m/s]
    predict_movers: bool = True
    mover_time: float = 1.0  # [s]: a second of warning (the horizon: 9 of 20 dev seeds)
    mover_speed: float = 0.15  # [m/s]
    speed_uncertainty: float = 1.0
    uncertainty_floor: float = 0.25  # [m/s]
    mover_margin: float = 0.05  # [m]
    receding_share: float = 1.0
    settled_speed: float = 0.15  # [m/s]

    def __post_init__(self) -> None:
        for name in ("acceleration", "horizon", "clearance_cap", "mover_time"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        for name in ("heading_weight", "clearance_weight", "speed_weight", "hit_margin",
                     "obstacle_speed", "mover_speed", "speed_uncertainty",
                     "uncertainty_floor", "mover_margin", "receding_share",
                     "settled_speed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        if isinstance(self.samples, bool) or not isinstance(self.samples, int) or \
                self.samples < 3 or self.samples % 2 == 0:
            raise ValueError(f"samples: expected an odd integer >= 3, got {self.samples!r}")


# -- the local planner, as pure functions ----------------------------------------------------
def dynamic_window(velocity: np.ndarray, max_speed: float, acceleration: float, dt: float,
                   samples: int) -> np.ndarray:
    """``V_s ∩ V_d`` sampled: the ``samples x samples`` grid over ``|v_i - v_i,0| <= a dt``
    whose speed is at most ``max_speed``, then the braking command (last row).

    :param velocity: v_0, the measured velocity [m/s] (scaled onto the speed disk if beyond).
    :param max_speed: [m/s].
    :param acceleration: a [m/s^2].
    :param dt: control step [s].
    :param samples: grid points per axis (odd: the grid holds ``v_0``).
    :returns: (C, 2) candidate velocities [m/s].
    """
    v0 = np.asarray(velocity, dtype=np.float64).reshape(2)
    speed = math.hypot(v0[0], v0[1])
    if speed > max_speed:
        v0 = v0 * (max_speed / speed)
        speed = max_speed
    reach = acceleration * dt
    grid = v0[None, :] + reach * _unit_grid(samples)
    grid = grid[np.einsum("ij,ij->i", grid, grid) <= (max_speed * (1.0 + 1e-12)) ** 2]
    brake = np.zeros((1, 2)) if speed <= reach else v0[None, :] * (1.0 - reach / speed)
    return np.concatenate((grid, brake))


@functools.lru_cache(maxsize=8)
def _unit_grid(samples: int) -> np.ndarray:
    """The ``samples x samples`` grid over [-1, 1]^2, (samples^2, 2)."""
    offsets = np.linspace(-1.0, 1.0, samples)
    x, y = np.meshgrid(offsets, offsets)
    grid = np.column_stack((x.reshape(-1), y.reshape(-1)))
    grid.setflags(write=False)
    return grid


def rollout_times(horizon: float, dt: float) -> np.ndarray:
    """The rollout's sample times ``dt, 2 dt, ..., horizon`` [s] (H,)."""
    return dt * np.arange(1, max(1, round(horizon / dt)) + 1)


def rollout(position: np.ndarray, candidates: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Each candidate held over the horizon: the positions ``p + v t`` at the sample times,
    (C, H, 2) [m]."""
    return position[None, None, :] + candidates[:, None, :] * times[None, :, None]


def clearance_profile(candidates: np.ndarray, times: np.ndarray, offsets: np.ndarray,
                      robot_radius: float, obstacle_speed: float = 0.0) -> np.ndarray:
    """Gap [m] between the robot's surface and the nearest point at every sample of the
    rollout, (C, H); ``inf`` where there are no points. A point that may move
    (``obstacle_speed > 0``) is grown by ``obstacle_speed * t`` at time ``t``: where it could
    be by then, at most.

    The samples are :func:`rollout`'s, ``p + v t``; with ``d = q - p`` the squared distance to
    a point ``q`` is ``|v|^2 t^2 - 2 t v.d + |d|^2``, of which only the last two terms depend
    on the point, so the (candidates x horizon x points) work is one product and a minimum.

    :param candidates: (C, 2) velocities [m/s].
    :param times: (H,) sample times [s].
    :param offsets: (P, 2) lidar returns relative to the robot, ``q - p`` [m].
    :param robot_radius: [m].
    :param obstacle_speed: the points' largest possible speed [m/s].
    """
    if len(offsets) == 0:
        return np.full((len(candidates), len(times)), math.inf)
    # v.d as (P, C), points leading: numpy reduces over a leading axis far faster than over
    # a short trailing one, and the product is too small to pay for a BLAS call
    along = offsets[:, 0:1] * candidates[None, :, 0] + offsets[:, 1:2] * candidates[None, :, 1]
    point_terms = (np.einsum("ij,ij->i", offsets, offsets)[:, None, None]
                   - (2.0 * times)[None, None, :] * along[:, :, None]).min(axis=0)
    speed2 = np.einsum("ij,ij->i", candidates, candidates)
    squared = speed2[:, None] * (times * times)[None, :] + point_terms
    return np.sqrt(np.maximum(squared, 0.0)) - robot_radius - obstacle_speed * times[None, :]


def predicted_clearance_profile(candidates: np.ndarray, times: np.ndarray,
                                offsets: np.ndarray, velocities: np.ndarray,
                                growth: np.ndarray, robot_radius: float) -> np.ndarray:
    """Gap [m] between the robot's surface and the nearest *predicted* point at every sample
    of the rollout, (C, H); ``inf`` where there are no points. Point ``j`` moves on at its
    tracked velocity ``u_j`` (:class:`agents.planners.tracking.ObjectTracker`) and is grown by
    ``growth_j * t``, the estimate's uncertainty.

    With ``d = q - p`` and ``w = v - u`` the squared distance at time ``t`` is ``|w|^2 t^2 -
    2 t w.d + |d|^2``: a (points x candidates x horizon) array.

    :param offsets: (P, 2) returns relative to the robot, ``q - p`` [m].
    :param velocities: (P, 2) their predicted velocities [m/s].
    :param growth: (P,) [m/s].
    """
    if len(offsets) == 0:
        return np.full((len(candidates), len(times)), math.inf)
    relative = candidates[None, :, :] - velocities[:, None, :]  # (P, C, 2)
    speed2 = np.einsum("pck,pck->pc", relative, relative)
    along = np.einsum("pck,pk->pc", relative, offsets)
    base = np.einsum("ij,ij->i", offsets, offsets)
    squared = (speed2[:, :, None] * (times * times)[None, None, :]
               - 2.0 * along[:, :, None] * times[None, None, :] + base[:, None, None])
    gaps = (np.sqrt(np.maximum(squared, 0.0))
            - growth[:, None, None] * times[None, None, :]).min(axis=0)
    return gaps - robot_radius


def free_time(profile: np.ndarray, times: np.ndarray, threshold: float) -> np.ndarray:
    """Time [s] of the last sample before the first whose gap is below ``threshold`` (0 when
    the first sample hits; ``inf`` when none does), (C,).

    :param profile: (C, H) gaps [m].
    :param times: (H,) sample times [s].
    """
    hits = profile < threshold
    before = np.concatenate(([0.0], times))[np.argmax(hits, axis=1)]
    return np.where(hits.any(axis=1), before, math.inf)


def free_distance(profile: np.ndarray, speeds: np.ndarray, times: np.ndarray,
                  threshold: float) -> np.ndarray:
    """``dist(v)``: distance [m] travelled up to :func:`free_time` (``inf`` when no sample
    hits).

    :param profile: (C, H) gaps [m].
    :param speeds: (C,) [m/s].
    :param times: (H,) sample times [s].
    """
    free = free_time(profile, times, threshold)
    return np.where(np.isinf(free), math.inf, speeds * np.where(np.isinf(free), 0.0, free))


def braking_distance(speeds: np.ndarray, acceleration: float, dt: float) -> np.ndarray:
    """One control step of reaction plus braking at ``a``: ``|v| dt + |v|^2 / (2 a)`` [m]."""
    return speeds * dt + speeds * speeds / (2.0 * acceleration)


def heading_term(position: np.ndarray, candidates: np.ndarray, target: np.ndarray, dt: float
                 ) -> np.ndarray:
    """``1 - theta / pi``, theta the angle between ``v`` and the direction from ``p + v dt``
    to the target; 0 for a zero velocity (C,)."""
    toward = target[None, :] - (position[None, :] + candidates * dt)
    cross = candidates[:, 0] * toward[:, 1] - candidates[:, 1] * toward[:, 0]
    dot = np.einsum("ij,ij->i", candidates, toward)
    theta = np.abs(np.arctan2(cross, dot))
    moving = np.hypot(candidates[:, 0], candidates[:, 1]) > 1e-9
    return np.where(moving, 1.0 - theta / math.pi, 0.0)


def objective(heading: np.ndarray, distance: np.ndarray, speeds: np.ndarray,
              params: DWAParams, max_speed: float) -> np.ndarray:
    """``G = alpha heading + beta clearance + gamma velocity`` with the terms of the module
    docstring (``clearance = min(dist, clearance_cap) / clearance_cap``).

    :param heading: (C,) heading term in [0, 1].
    :param distance: (C,) ``dist(v)`` [m] (``inf`` for no hit within the horizon).
    :param speeds: (C,) [m/s].
    """
    cap = params.clearance_cap
    return (params.heading_weight * heading
            + params.clearance_weight * np.minimum(distance, cap) / cap
            + params.speed_weight * speeds / max_speed)


@dataclass(frozen=True)
class DWAChoice:
    """One step of the local planner, for tests and plots.

    :param candidates: (C, 2) the sampled window, braking command last [m/s].
    :param free_time: (C,) time [s] of the rollout's last sample before its first hit.
    :param distance: (C,) ``dist(v)`` [m].
    :param admissible: (C,) in ``V_a``.
    :param heading: (C,) heading term.
    :param score: (C,) ``G``; ``-inf`` for the inadmissible.
    :param index: the chosen candidate.
    """

    candidates: np.ndarray
    free_time: np.ndarray
    distance: np.ndarray
    admissible: np.ndarray
    heading: np.ndarray
    score: np.ndarray
    index: int

    @property
    def velocity(self) -> np.ndarray:
        """The chosen command [m/s]."""
        return self.candidates[self.index]


def _within(offsets: np.ndarray, reach: float) -> np.ndarray:
    """The offsets (N, 2) [m] no longer than ``reach`` [m]."""
    return offsets[np.einsum("ij,ij->i", offsets, offsets) <= reach * reach]


def dwa_choose(position: np.ndarray, velocity: np.ndarray, target: np.ndarray,
               static_points: np.ndarray, moving_points: np.ndarray, robot_radius: float,
               max_speed: float, dt: float, params: DWAParams,
               moving_velocities: np.ndarray | None = None,
               moving_growth: np.ndarray | None = None,
               settled_points: np.ndarray | None = None) -> DWAChoice:
    """The local planner's step (module docstring): sample ``V_s ∩ V_d``, roll out, keep
    ``V_a``, maximise ``G``.

    :param position: robot centre [m].
    :param velocity: measured velocity [m/s].
    :param target: the lookahead point [m].
    :param static_points: (P, 2) lidar returns the known map explains [m].
    :param moving_points: (Q, 2) the other returns [m]: without ``moving_velocities`` they
        may move at up to ``params.obstacle_speed`` (grown by it); with them, predicted.
    :param robot_radius: [m].
    :param max_speed: [m/s].
    :param dt: control step [s].
    :param moving_velocities: (Q, 2) each moving return's predicted velocity [m/s] (the
        tracker's), or ``None``.
    :param moving_growth: (Q,) how fast [m/s] each predicted return is grown along the
        rollout (the estimate's uncertainty; ``params.obstacle_speed`` for an untracked one).
    :param settled_points: (S, 2) returns the known map does not explain that the tracker
        takes for static [m]: treated as ``static_points`` grown by ``params.settled_speed``
        (a static unknown obstacle, or a mover that slowed to a crawl).
    """
    candidates = dynamic_window(velocity, max_speed, params.acceleration, dt, params.samples)
    speeds = np.hypot(candidates[:, 0], candidates[:, 1])
    # only returns within reach of the horizon can change a term
    reach = (float(speeds.max()) * params.horizon + params.clearance_cap + robot_radius
             + params.hit_margin)
    static_offsets = _within(static_points - position[None, :], reach)
    times = rollout_times(params.horizon, dt)
    profile = clearance_profile(candidates, times, static_offsets, robot_radius)
    if settled_points is not None and len(settled_points):
        settled_offsets = _within(settled_points - position[None, :],
                                  reach + params.settled_speed * params.horizon)
        if len(settled_offsets):
            profile = np.minimum(profile, clearance_profile(
                candidates, times, settled_offsets, robot_radius, params.settled_speed))
            static_offsets = np.concatenate((static_offsets, settled_offsets))
    predicted = moving_velocities is not None
    moving_profile = None
    if predicted and len(moving_points):
        velocities = np.asarray(moving_velocities, dtype=np.float64).reshape(-1, 2)
        growth = (np.full(len(moving_points), params.obstacle_speed) if moving_growth is None
                  else np.asarray(moving_growth, dtype=np.float64).reshape(-1))
        offsets_all = moving_points - position[None, :]
        # a mover is not trusted to clear the way: the part of its velocity that takes it
        # away from the robot is dropped (a walker ahead may slow down; the filter lags)
        lengths = np.maximum(np.hypot(offsets_all[:, 0], offsets_all[:, 1]), 1e-9)
        receding = np.maximum(np.einsum("ij,ij->i", velocities, offsets_all) / lengths, 0.0)
        velocities = velocities - (params.receding_share * receding / lengths)[:, None] \
            * offsets_all
        # a point can come at most |u| + growth closer per second
        closing = np.hypot(velocities[:, 0], velocities[:, 1]) + growth
        near = (np.einsum("ij,ij->i", offsets_all, offsets_all)
                <= (reach + closing * params.horizon) ** 2)
        moving_offsets = offsets_all[near]
        if len(moving_offsets):
            moving_profile = predicted_clearance_profile(
                candidates, times, moving_offsets, velocities[near], growth[near],
                robot_radius) - params.mover_margin
    else:
        moving_offsets = _within(moving_points - position[None, :],
                                 reach + params.obstacle_speed * params.horizon)
        if len(moving_offsets):
            profile = np.minimum(profile, clearance_profile(
                candidates, times, moving_offsets, robot_radius, params.obstacle_speed))
    threshold = params.hit_margin
    offsets = np.concatenate((static_offsets, moving_offsets))
    if len(offsets):
        now = math.sqrt(float(np.min(np.einsum("ij,ij->i", offsets, offsets)))) - robot_radius
        threshold = min(threshold, now)  # already inside the margin: a hit is getting closer
    if moving_profile is not None:
        # a mover does not wait for the robot to stop: a candidate is admissible when the
        # robot can stop before what stands still, and no predicted mover reaches it within
        # ``mover_time`` (or the candidate stays free longest of all)
        mover_free = free_time(moving_profile, times, threshold)
        # what a tracked return's velocity predicts may be wrong (a wall's returns slide along
        # it as the robot moves, and read as a mover): the robot must also be able to stop
        # before where each of them is now
        static_profile = np.minimum(profile, clearance_profile(
            candidates, times, moving_offsets, robot_radius, 0.0))
        profile = np.minimum(profile, moving_profile)
    free = free_time(profile, times, threshold)
    distance = np.where(np.isinf(free), math.inf, speeds * np.where(np.isinf(free), 0.0, free))
    if moving_profile is not None:
        static_free = free_time(static_profile, times, threshold)
        static_distance = np.where(np.isinf(static_free), math.inf,
                                   speeds * np.where(np.isinf(static_free), 0.0, static_free))
        static_ok = static_distance >= braking_distance(speeds, params.acceleration, dt)
        admissible = static_ok & (mover_free >= params.mover_time)
    else:
        admissible = distance >= braking_distance(speeds, params.acceleration, dt)
    heading = heading_term(position, candidates, target, dt)
    value = objective(heading, distance, speeds, params, max_speed)
    score = np.where(admissible, value, -math.inf)
    if admissible.any():
        index = int(np.argmax(score))
    elif moving_profile is not None:
        # boxed in by movers: the candidate whose smallest predicted gap over the next
        # ``mover_time`` is largest (room now counts more than room later)
        # among those that can stop before what stands still, if any
        early = times <= params.mover_time + 1e-9
        room = profile[:, early].min(axis=1)
        index = int(np.argmax(np.where(static_ok, room, -math.inf) if static_ok.any()
                              else room))
    else:  # nothing can stop in time: put off the hit the longest, then gain the most room
        longest = free >= free.max() - 1e-9
        index = int(np.argmax(np.where(longest, profile[:, 0], -math.inf)))
    return DWAChoice(candidates, free, distance, admissible, heading, score, index)


# -- the policy -------------------------------------------------------------------------------
class DWAPolicy(LayeredPolicy):
    """A* + DWA: the global layer shared with IAPF and the local planner above.

    With a differential-drive robot (``info["kinematics"] == "diff"``) the local planner is
    the original DWA in ``(v, w)``, :func:`agents.planners.unicycle.dwa_unicycle_choose`, its
    window from the published acceleration limits.

    :param params: the local planner's parameters; ``DWAParams()`` by default.
    :param layer_params: the global layer's; ``GlobalLayerParams()`` (IAPF's) by default.
    :param diff_params: the diff-drive DWA's; ``DWAUnicycleParams()`` by default.
    """

    def __init__(self, params: DWAParams | None = None,
                 layer_params: GlobalLayerParams | None = None,
                 diff_params: DWAUnicycleParams | None = None) -> None:
        super().__init__(layer_params)
        self.params = DWAParams() if params is None else params
        self.diff_params = DWAUnicycleParams() if diff_params is None else diff_params
        self.last_choice: DWAChoice | DWAUnicycleChoice | None = None
        self.tracker: ObjectTracker | None = None
        self.static_speed = 0.1  # [m/s]: a tracked object slower along the line is static
        self.window_params = self.params

    def _on_reset(self, episode: EpisodeInfo) -> None:
        self.tracker = None
        # the window from the robot's published limit when it has one (module docstring)
        self.window_params = (self.params if episode.max_accel is None else replace(
            self.params, acceleration=episode.max_accel / math.sqrt(2.0)))
        super()._on_reset(episode)

    def _local_command(self, perception: Perception, step: GlobalStep
                       ) -> np.ndarray | DriveCommand:
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        if episode.drive_limits is not None:
            return self._diff_command(perception, step)
        params = self.window_params
        if step.target is None:  # no path: brake within the window
            self.last_choice = None
            if params.predict_movers:
                self._track(perception, step)
            return dynamic_window(perception.velocity, episode.max_speed,
                                  params.acceleration, episode.dt, 3)[-1]
        hit = perception.ranges < episode.lidar_max_range * (1.0 - 1e-6)
        moving = hit & step.unexplained
        if not params.predict_movers:
            choice = dwa_choose(perception.position, perception.velocity, step.target,
                                step.points[hit & ~moving], step.points[moving],
                                episode.robot_radius, episode.max_speed, episode.dt, params)
            self.last_choice = choice
            return choice.velocity
        # the tracked movers' predicted positions (module docstring): one tracker, the same
        # as IAPF's, its velocities per return; a static unknown obstacle stays a point
        objects = self._track(perception, step)
        mapper = self.mapper
        confirmed = (None if mapper is None
                     else mapper.confirmed(mapper.grid.spec.flat_of_points(step.points)))
        velocities, growth, static = return_motion(
            objects, len(moving), confirmed, static_speed=params.mover_speed,
            untracked_speed=params.obstacle_speed, uncertainty=params.speed_uncertainty,
            floor=params.uncertainty_floor)
        settled = moving & static
        moving &= ~static
        choice = dwa_choose(perception.position, perception.velocity, step.target,
                            step.points[hit & ~step.unexplained], step.points[moving],
                            episode.robot_radius, episode.max_speed, episode.dt, params,
                            velocities[moving], growth[moving], step.points[settled])
        self.last_choice = choice
        return choice.velocity

    def _track(self, perception: Perception, step: GlobalStep) -> list[TrackedObject]:
        """This scan folded into the tracker (made at the episode's first step)."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        if self.tracker is None:
            self.tracker = ObjectTracker.for_lidar(episode.dt, episode.range_std)
        return self.tracker.update(perception.position, step.points, perception.ranges,
                                   step.unexplained)

    def _diff_command(self, perception: Perception, step: GlobalStep) -> DriveCommand:
        """The diff-drive DWA's ``(v, w)``; braking in the window while there is no path."""
        episode = self.episode
        if episode is None or episode.drive_limits is None:
            raise RuntimeError("expected a diff episode, got none")
        limits = episode.drive_limits
        if step.target is None:
            self.last_choice = None
            v_low, v_high, w_low, w_high = velocity_window(perception.speed,
                                                           perception.turn_rate, limits,
                                                           episode.dt)
            return DriveCommand(min(max(0.0, v_low), v_high), min(max(0.0, w_low), w_high))
        hit = perception.ranges < episode.lidar_max_range * (1.0 - 1e-6)
        moving = hit & step.unexplained
        if self.tracker is None:
            self.tracker = ObjectTracker.for_lidar(episode.dt, episode.range_std)
        objects = self.tracker.update(perception.position, step.points, perception.ranges,
                                      step.unexplained)
        if moving.any():
            # only what may move grows: an object tracked over two scans or more whose range
            # rate is below ``static_speed``, its returns on confirmed cells, is static (the
            # diff robot cannot sidestep, and growing a static unknown obstacle it passes at
            # a few centimetres would make every way forward inadmissible); one just seen,
            # closing in or receding, may move
            static = np.zeros(len(moving), dtype=bool)
            for obj in objects:
                if obj.age >= 2 and obj.speed < self.static_speed:
                    static[obj.beams] = True
            mapper = self.mapper
            if mapper is not None:  # and on cells two scans have confirmed
                static &= mapper.confirmed(mapper.grid.spec.flat_of_points(step.points))
            moving &= ~static
        choice = dwa_unicycle_choose(perception.position, perception.heading, perception.speed,
                                     perception.turn_rate, step.target,
                                     step.points[hit & ~moving], step.points[moving],
                                     episode.robot_radius, limits, episode.dt, self.diff_params)
        self.last_choice = choice
        return choice.command
