"""The paper's Improved Artificial Potential Field (section 4, Figure 2): global A* on a cost map
that the lidar keeps up to date, shaping a local potential field.

IAPF is the global layer of :mod:`agents.planners.global_layer` (steps 1, 2 and 4 of the
paper's flow chart) plus the local potential field below (step 3):

1. *Map construction.* A cost grid (:mod:`agents.planners.occupancy`: lethal only where the
   robot disk would touch an obstacle, a decaying inflation cost beyond) of the known map,
   completed every control step by :class:`agents.planners.mapping.LidarMapper` from the
   evidence of the scans.
2. *Global planning.* A* (eqs. 11-13, each step weighted by the cost map) from the start to
   the goal (:mod:`agents.planners.astar`).
3. *Local planning.* The command follows the force of a local field (eqs. 9-10):

   - the attraction of eqs. (5)-(6) toward the path point ``lookahead`` ahead of the robot's
     projection on the global path;
   - Khatib repulsions (eqs. 7-8) from the known map (each known circle and wall, from its
     exact geometry, within ``map_influence``);
   - Khatib repulsions from what the lidar senses and the known map does not explain (unknown
     and moving obstacles), one point per object (its nearest return). An object with at
     least half of its returns on cells confirmed by two scans (a static obstacle's surface is
     hit scan after scan) repels with the known map's gain and reach
     (``sensed_repulsion_gain``, ``sensed_influence``): once sensed, an unknown obstacle is in
     the map like a known one. A *fresh* object (a mover, whose returns keep landing on new
     cells, or an obstacle just seen) repels harder and from farther
     (``fresh_repulsion_gain``, ``fresh_influence``): the global path may not account for it
     yet. The global path has been planned clear of the known map and of the sensed obstacles
     as the map holds them, so the other static repulsions keep the robot off the surfaces
     (corner-cutting, a narrow passage) but may not cancel more than ``map_push_back`` of the
     attraction along its direction: a passage the planner found open is not made a local
     minimum by the field (with the classical field a 0.5 m passage is one); what the plan has
     not yet seen is left to the replan and to the safety filter below. Each static
     repulsion is also capped at ``repulsion_step_share * rho / dt``: one control step never
     moves the robot by more than that share of its clearance, so that two obstacles a few
     centimetres away on either side centre the robot instead of throwing it from one to the
     other (Khatib's field is stiffer than a 10 Hz loop near contact);
   - the dynamic repulsion of Ge & Cui (2002) from the objects that move (tracked over three
     scans, faster than ``mover_speed`` along the line of sight: the speed that
     :class:`agents.planners.tracking.ObjectTracker` estimates from successive scans): with
     ``v_RO = (v_robot - v_object) . n_RO`` the approach speed along the unit vector ``n_RO``
     from the robot to the object, ``rho_s`` the clearance and ``rho_m = v_RO^2 / (2 a_max)``
     the distance needed to stop that approach at ``a_max = braking_acceleration``,
     ``U = eta_d (1/(rho_s - rho_m) - 1/rho0_d)`` while ``v_RO > 0`` and ``rho_s - rho_m <
     rho0_d``, whose force is ``F1 + F2``, ``F1 = -eta_d (1 + v_RO / a_max) / (rho_s -
     rho_m)^2 n_RO`` (away from it, stronger the faster it closes) and ``F2 = eta_d v_RO
     v_RO_perp / (rho_s a_max (rho_s - rho_m)^2) n_perp`` (sideways, along the relative
     velocity across the line of sight: the robot dodges to the side it is already passing;
     nearly head-on, where that side is undefined, it steps aside, as hard as ``F1`` pushes
     back, to whichever side of the line of sight its lidar sees farther, the right on a
     tie). ``v_robot`` is the velocity the static field asks for, not the measured one (the
     env's robot takes each command at once, and a repulsion that vanishes as soon as the
     robot turns away would chatter).

   The force is read as a velocity [m/s], capped at max speed. The *predictive step*
   (:func:`avoid_predicted`, issue 21) then looks ahead along it: the movers tracked by
   :class:`agents.planners.tracking.ObjectTracker` (a constant-velocity Kalman filter of each
   object's centre over scans; those fresh, tracked over three scans and moving, see
   :func:`predicted_movers`) move on at their filtered velocities, and if the command would
   bring the robot within ``margin`` (plus the estimate's uncertainty) of one within
   ``horizon``, it is replaced by the candidate velocity minimising ``|v - command| + w / ttc``
   that meets the safety filter's half-planes (below): slowing down or waiting lets a crosser
   by, a turn passes behind it. On the diff robot the step is taken in ``(v, w)`` instead
   (:func:`avoid_predicted_drive`, after the controller): over manoeuvres inside the
   acceleration limits (a target speed and heading, :func:`manoeuvre_rollout`), and with the
   slow movers that only free space tells from static surfaces predicted too
   (:mod:`agents.planners.free_space`). The
   command is then passed through a *safety filter*: for every known circle, wall and
   unexplained return within ``safety_range``, with ``n`` the unit vector toward it, ``rho``
   the clearance and ``u`` its estimated velocity along ``n``, the command must satisfy ``v . n
   <= u + (rho - safety_clearance) / safety_time`` (the clearance then decays at most
   exponentially, with time constant ``safety_time``, toward ``safety_clearance``, a discrete
   control barrier function). The filtered command is the velocity nearest to the field's that
   meets every constraint (a small quadratic programme, solved exactly). Only an approach
   counts in ``u`` (a receding object does not let the robot close in faster). This is what
   keeps a robot fleeing a mover off the known obstacles behind it.
4. *Real-time update.* Replanning when a sensed obstacle blocks the path, on a stall, a
   review of the route with hysteresis while the map changes, and retries when there is no
   path (the global layer).

Never a sitting duck: while there is no path (``status`` ``"waiting"`` or ``"stopped"``) the
attraction is off, but the dynamic repulsion and the safety filter keep acting, so the robot
steps away from a mover closing in; with nothing moving it stands still.

Goal next to an obstacle ("goal non-reachable with obstacle nearby", GNRON): within
``goal_radius`` of the goal the static repulsive potential is multiplied by ``s = (d_goal /
goal_radius)^2`` (Ge & Cui, "New potential functions for mobile robot path planning", IEEE
Trans. Robotics and Automation 16(5), 2000, with the factor saturated at 1 beyond
``goal_radius``). The field stays conservative: its force is ``s F_rep - U_rep grad(s)``, whose
second term points at the goal, and the goal is the field's minimum however close an obstacle
is. The planner also lets a goal inside a lethal cell be reached (it snaps the grid goal to the
nearest free cell and keeps the true goal as the last waypoint).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agents.planners.apf import MIN_CLEARANCE, speed_mapping
from agents.planners.free_space import FreeSpaceMemory
from agents.planners.global_layer import GlobalLayerParams, GlobalStep, LayeredPolicy
from agents.planners.occupancy import DEFAULT_RESOLUTION, CostModel
from agents.planners.policy import DRIVE_MARGIN, EpisodeInfo, Perception
from agents.planners.tracking import ObjectTracker, TrackedObject
from agents.planners.unicycle import (
    DriveCommand,
    DriveLimits,
    arc_rollout,
    guard_scan,
    wrap_angle,
)

SEEN_MOVING_SCANS = 2  # scans of free-space evidence after which a track is a mover


@dataclass(frozen=True)
class PredictionParams:
    """The predictive step of the local planner (:func:`avoid_predicted`).

    :param horizon: a collision predicted later than this is ignored [s]: 3 s, so that a
        mover faster than the robot (a crosser at 1.5 m/s) is seen coming while a side-step
        still leaves its way.
    :param drive_horizon: the same for the differential-drive robot [s], longer: it needs
        about a second to turn away and speed up before it can leave a mover's way.
    :param ttc_weight: weight of the time-to-collision penalty ``w / ttc`` [m], against the
        deviation from the field's velocity [m/s]: 2 m, so that a contact predicted within
        2 s weighs more than a full-speed side-step (at 0.5 m a contact in half a second
        weighed as much, and the robot ran ahead of a faster mover until it was caught).
    :param drive_ttc_weight: the same for the differential-drive robot's manoeuvres [m]
        (:func:`avoid_predicted_drive`).
    :param margin: kept between the robot's disk and a mover's predicted disk [m].
    :param speed_samples: candidate speeds (from 0 to the max speed, evenly).
    :param direction_samples: candidate directions.
    :param uncertainty: the margin grows by this many velocity standard deviations of the
        track times half the horizon.
    :param depth_weight: differential drive: weight of how deep a manoeuvre goes into a
        mover's grown disk over the horizon [1/m] (:func:`avoid_predicted_drive`).
    """

    horizon: float = 3.0  # [s]
    drive_horizon: float = 3.5  # [s]
    ttc_weight: float = 2.0  # [m]
    drive_ttc_weight: float = 0.5  # [m]
    margin: float = 0.1  # [m]
    speed_samples: int = 5
    direction_samples: int = 24
    uncertainty: float = 0.5
    depth_weight: float = 10.0  # [1/m]: 0.1 m deeper weighs a whole deviation

    def __post_init__(self) -> None:
        for name in ("horizon", "drive_horizon", "ttc_weight", "drive_ttc_weight", "margin",
                     "uncertainty", "depth_weight"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {value!r}")
        for name in ("speed_samples", "direction_samples"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 2:
                raise ValueError(f"{name}: expected an integer >= 2, got {value!r}")


@dataclass(frozen=True)
class IAPFParams:
    """Parameters of the hybrid (units in brackets; the reasons beside the defaults).

    Global layer (:mod:`agents.planners.global_layer`):

    :param resolution: grid cell side [m]: a quarter of the robot's diameter.
    :param lethal_tolerance: clearance [m] under which the cost map takes the robot to touch.
    :param inflation_distance: clearance beyond the tolerance [m] where the cost map's
        inflation ends.
    :param inflation_gain: the inflation's extra cost factor at contact.
    :param decay_length: the inflation's exponential decay length [m].
    :param lookahead: arc length [m] from the robot's projection to the attraction point.
    :param replan_interval: shortest time between two replans triggered by a blocked path [s].
    :param stall_window: time over which progress is measured for stall detection [s].
    :param stall_distance: moving less than this over the window is a stall [m].
    :param retry_interval: time between retries when no path exists [s].
    :param max_retries: failed plans allowed in an episode before stopping for good.
    :param review_interval: time between two reviews of the route while the map changes [s].
    :param switch_share: a reviewed route must cost less than ``1 - switch_share`` of the
        current route's remaining cost...
    :param switch_margin: ...and ``switch_margin`` [m] less (hysteresis).

    Local field:

    :param attraction_gain: k of eq. (6) [1/s]; ``k * lookahead`` is the cruise speed [m/s].
    :param map_repulsion_gain: eta of eq. (8) for the known circles and walls [m^4/s].
    :param map_influence: rho0 of eq. (7) for them [m].
    :param map_push_back: largest share of the attraction the static repulsions may cancel
        along the direction of the attraction (0-1).
    :param repulsion_step_share: largest share of its clearance one control step of a static
        repulsion may move the robot (0-1): each force is capped at ``share * rho / dt``.
    :param sensed_repulsion_gain: eta for unexplained returns (unknown, moving) [m^4/s].
    :param sensed_influence: rho0 for unexplained returns [m].
    :param fresh_repulsion_gain: eta for a *fresh* sensed object (fewer than half of its
        returns on cells confirmed by two scans: a mover, or an obstacle just seen), which the
        global path may not account for yet; not capped by ``map_push_back`` [m^4/s].
    :param fresh_influence: rho0 for fresh objects [m].
    :param mover_repulsion_gain: eta_d of the dynamic repulsion [m^2/s].
    :param mover_influence: rho0_d of the dynamic repulsion [m].
    :param braking_acceleration: a_max of the dynamic repulsion [m/s^2].
    :param mover_speed: objects estimated faster than this are movers [m/s].
    :param safety_clearance: clearance the safety filter converges to [m].
    :param safety_time: time constant of the safety filter [s].
    :param safety_range: obstacles within this clearance enter the safety filter [m].
    :param goal_radius: radius of the GNRON scaling around the goal [m].
    :param guard_obstacle_speed: differential drive only: the speed [m/s] at which the (v, w)
        safety filter (:func:`guard_drive`) lets a return the known map does not explain
        come toward the robot along the path it would brake on.
    :param prediction: the predictive step on the movers' tracked velocities
        (:func:`avoid_predicted`), or ``None`` for the reactive planner alone.
    :param predicted_mover_speed: a fresh object tracked over three scans or more whose
        filtered speed exceeds this [m/s] enters the prediction (as does any that
        :meth:`IAPFPolicy.is_mover` calls a mover).
    """

    resolution: float = DEFAULT_RESOLUTION  # [m]
    lethal_tolerance: float = CostModel.lethal_tolerance  # [m]
    inflation_distance: float = CostModel.inflation_distance  # [m]
    inflation_gain: float = CostModel.inflation_gain
    decay_length: float = CostModel.decay_length  # [m]
    lookahead: float = 0.8  # [m]
    replan_interval: float = 0.5  # [s]: five control steps, time for a scan to confirm
    stall_window: float = 2.0  # [s]
    stall_distance: float = 0.2  # [m]: a tenth of what the robot covers in the window
    retry_interval: float = 1.0  # [s]
    max_retries: int = 10
    review_interval: float = 5.0  # [s]: a few metres of new map between two reviews
    switch_share: float = 0.1  # a tenth cheaper...
    switch_margin: float = 0.5  # [m]: ...and half a metre: about a robot's lookahead
    attraction_gain: float = 1.25  # [1/s]: full speed (1 m/s) at the lookahead
    map_repulsion_gain: float = 0.002  # [m^4/s]: 0.5 m/s at 0.05 m clearance
    map_influence: float = 0.5  # [m]
    map_push_back: float = 0.7
    repulsion_step_share: float = 0.5
    sensed_repulsion_gain: float = 0.002  # [m^4/s]: as the known map's, once sensed
    sensed_influence: float = 0.5  # [m]
    fresh_repulsion_gain: float = 0.05  # [m^4/s]: 1.3 m/s at 0.3 m clearance
    fresh_influence: float = 1.0  # [m]
    mover_repulsion_gain: float = 0.005  # [m^2/s]: 0.5 m/s 0.12 m beyond a 1 m/s braking
    mover_influence: float = 1.0  # [m]
    braking_acceleration: float = 2.0  # [m/s^2]
    mover_speed: float = 0.25  # [m/s]
    safety_clearance: float = 0.03  # [m]: the cost map's tolerance plus the env's 0.01 m
    safety_time: float = 0.25  # [s]: two and a half control steps
    safety_range: float = 1.0  # [m]
    goal_radius: float = 1.0  # [m]
    guard_obstacle_speed: float = 0.5  # [m/s]: the dynamic suite's fastest mover
    prediction: PredictionParams | None = PredictionParams()
    predicted_mover_speed: float = 0.2  # [m/s]

    def __post_init__(self) -> None:
        for name in ("resolution", "lookahead", "attraction_gain", "map_repulsion_gain",
                     "map_influence", "sensed_repulsion_gain", "sensed_influence",
                     "fresh_repulsion_gain", "fresh_influence",
                     "mover_repulsion_gain", "mover_influence", "braking_acceleration",
                     "mover_speed", "safety_time", "safety_range",
                     "goal_radius", "replan_interval", "stall_window", "stall_distance",
                     "retry_interval", "review_interval"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        for name in ("map_push_back", "repulsion_step_share"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name}: expected a share in [0, 1], got {value!r}")
        if not (isinstance(self.safety_clearance, (int, float))
                and math.isfinite(self.safety_clearance) and self.safety_clearance >= 0.0):
            raise ValueError(f"safety_clearance: expected a distance >= 0 [m], got "
                             f"{self.safety_clearance!r}")
        if isinstance(self.max_retries, bool) or not isinstance(self.max_retries, int) or \
                self.max_retries < 0:
            raise ValueError(f"max_retries: expected an integer >= 0, got {self.max_retries!r}")
        self.cost_model()  # checks the cost map's parameters

    def cost_model(self) -> CostModel:
        """The cost map's function."""
        return CostModel(self.lethal_tolerance, self.inflation_distance, self.inflation_gain,
                         self.decay_length)

    def layer_params(self) -> GlobalLayerParams:
        """The parameters of the global layer (map, A*, replanning, lookahead)."""
        return GlobalLayerParams(
            resolution=self.resolution, cost_model=self.cost_model(),
            lookahead=self.lookahead, replan_interval=self.replan_interval,
            stall_window=self.stall_window, stall_distance=self.stall_distance,
            retry_interval=self.retry_interval, max_retries=self.max_retries,
            review_interval=self.review_interval, switch_share=self.switch_share,
            switch_margin=self.switch_margin)


def repulsion(position: np.ndarray, points: np.ndarray, robot_radius: float,
              gain: np.ndarray | float, influence: np.ndarray | float,
              rate_cap: float | None = None) -> tuple[float, np.ndarray]:
    """Eqs. (7)-(8) summed over point obstacles: (total potential, total force [m/s]).

    :param points: (N, 2) obstacle points [m]; rho is the distance minus the robot radius.
    :param gain: eta per point (or one for all) [m^4/s].
    :param influence: rho0 per point (or one for all) [m].
    :param rate_cap: if given [1/s], each point's force is at most ``rate_cap * rho`` (see
        :class:`IAPFPolicy`: a control step never moves the robot by more than a share of
        its clearance).
    """
    if len(points) == 0:
        return 0.0, np.zeros(2)
    offsets = position[None, :] - points
    distances = np.hypot(offsets[:, 0], offsets[:, 1])
    rho = np.maximum(distances - robot_radius, MIN_CLEARANCE)
    term = np.maximum(1.0 / rho - 1.0 / influence, 0.0)  # zero beyond rho0 (eq. 7)
    potential = float(0.5 * np.sum(gain * term * term))
    magnitude = gain * term / (rho * rho)
    if rate_cap is not None:
        magnitude = np.minimum(magnitude, rate_cap * rho)
    return potential, (magnitude / np.maximum(distances, 1e-12)) @ offsets


def goal_scaling(position: np.ndarray, goal: np.ndarray, radius: float
                 ) -> tuple[float, np.ndarray]:
    """GNRON factor ``s = min(1, d/R)^2`` on the repulsive potential and its gradient (Ge & Cui
    2000, saturated beyond R)."""
    offset = position - goal
    distance = math.hypot(offset[0], offset[1])
    if distance >= radius:
        return 1.0, np.zeros(2)
    return (distance / radius) ** 2, 2.0 * offset / (radius * radius)


def dynamic_repulsion(position: np.ndarray, velocity: np.ndarray, point: np.ndarray,
                      object_velocity: np.ndarray, robot_radius: float, gain: float,
                      influence: float, braking: float,
                      side: float | Callable[[], float] = 1.0) -> np.ndarray:
    """Ge & Cui (2002)'s repulsion from a moving obstacle point (see the module docstring):
    ``F1 + F2`` [m/s], zero unless the robot and the object close in on each other.

    :param velocity: the robot's velocity [m/s].
    :param point: the object's nearest point [m].
    :param object_velocity: its velocity [m/s].
    :param gain: eta_d [m^2/s]; ``influence``: rho0_d [m]; ``braking``: a_max [m/s^2].
    :param side: nearly head-on, step to the right of the line of sight (1) or to its left
        (-1); a function giving it, called only then.
    """
    dx, dy = float(point[0] - position[0]), float(point[1] - position[1])
    distance = math.hypot(dx, dy)
    if distance < 1e-9:
        return np.zeros(2)
    nx, ny = dx / distance, dy / distance  # n_RO: robot to obstacle
    rx = float(velocity[0] - object_velocity[0])
    ry = float(velocity[1] - object_velocity[1])
    approach = rx * nx + ry * ny  # v_RO
    if approach <= 0.0:
        return np.zeros(2)
    rho_s = max(distance - robot_radius, MIN_CLEARANCE)
    rho_m = approach * approach / (2.0 * braking)
    # below rho_m a collision cannot be avoided at a_max (undefined in the paper): saturate
    margin = max(rho_s - rho_m, 0.05)
    if rho_s - rho_m >= influence:
        return np.zeros(2)
    push = gain * (1.0 + approach / braking) / (margin * margin)
    force_x, force_y = -push * nx, -push * ny
    across_x, across_y = rx - approach * nx, ry - approach * ny
    across = math.hypot(across_x, across_y)
    if across > 1e-9:
        side = gain * approach * across / (rho_s * braking * margin * margin)
        force_x += side * across_x / across
        force_y += side * across_y / across
    if across < 0.5 * approach:
        # nearly head-on, F2 has no side to choose: step aside (``side``) as hard as F1
        # pushes back, so that a robot with no room behind it still gets out of the way
        sign = side() if callable(side) else side
        dodge = push * (1.0 - across / (0.5 * approach)) * sign
        force_x += dodge * ny
        force_y -= dodge * nx
    return np.array((force_x, force_y))


def safety_filter(command: np.ndarray, normals: list[tuple[float, float]],
                  bounds: list[float], max_speed: float) -> np.ndarray:
    """The velocity [m/s] nearest to ``command`` with ``v . n_i <= b_i`` for every constraint
    and ``|v| <= max_speed`` (see the module docstring).

    A two-dimensional quadratic programme with a handful of constraints, solved exactly: the
    optimum is the command itself, or its projection on one constraint's line, or the meeting
    point of two lines, whichever of these is feasible and nearest; the speed disk enters as a
    16-sided polygon inscribed in it only when the optimum is too fast. When the constraints
    contradict each other (boxed in by what closes in from several sides) the command that
    violates the worst of them least is returned.

    :param normals: unit vectors ``n_i`` toward each obstacle.
    :param bounds: ``b_i`` [m/s].
    """
    vx, vy = float(command[0]), float(command[1])
    speed = math.hypot(vx, vy)
    if speed > max_speed:
        vx, vy = vx * (max_speed / speed), vy * (max_speed / speed)
    lines = list(zip(normals, bounds, strict=True))
    best = _nearest_feasible(vx, vy, lines)
    if best is not None and math.hypot(*best) <= max_speed * (1.0 + 1e-9):
        return np.array(best)
    disk = [((math.cos(k * math.pi / 8.0), math.sin(k * math.pi / 8.0)),
             max_speed * math.cos(math.pi / 16.0)) for k in range(16)]
    best = _nearest_feasible(vx, vy, lines + disk)
    if best is not None:
        return np.array(best)
    # infeasible: the least worst violation, by a few cyclic projections
    for _ in range(20):
        for (nx, ny), bound in lines:
            excess = vx * nx + vy * ny - bound
            if excess > 0.0:
                vx, vy = vx - excess * nx, vy - excess * ny
        speed = math.hypot(vx, vy)
        if speed > max_speed:
            vx, vy = vx * (max_speed / speed), vy * (max_speed / speed)
    return np.array((vx, vy))


def _nearest_feasible(vx: float, vy: float, lines: list[tuple[tuple[float, float], float]]
                      ) -> tuple[float, float] | None:
    """The point nearest to (vx, vy) in the intersection of half-planes ``n . v <= b``."""
    tolerance = 1e-9

    def feasible(x: float, y: float) -> bool:
        return all(x * nx + y * ny <= bound + tolerance for (nx, ny), bound in lines)

    if feasible(vx, vy):
        return vx, vy
    best: tuple[float, float] | None = None
    best_distance = math.inf
    for (nx, ny), bound in lines:
        excess = vx * nx + vy * ny - bound
        if excess <= 0.0:
            continue
        x, y = vx - excess * nx, vy - excess * ny
        distance = excess
        if distance < best_distance and feasible(x, y):
            best, best_distance = (x, y), distance
    count = len(lines)
    for i in range(count):
        (ax, ay), a_bound = lines[i]
        for j in range(i + 1, count):
            (bx, by), b_bound = lines[j]
            determinant = ax * by - ay * bx
            if abs(determinant) < 1e-12:
                continue
            x = (a_bound * by - b_bound * ay) / determinant
            y = (ax * b_bound - bx * a_bound) / determinant
            distance = math.hypot(x - vx, y - vy)
            if distance < best_distance and feasible(x, y):
                best, best_distance = (x, y), distance
    return best


def filter_command(episode: EpisodeInfo, known: np.ndarray, position: np.ndarray,
                   command: np.ndarray, points: np.ndarray, unexplained: np.ndarray,
                   objects: list[TrackedObject], safety_clearance: float, safety_time: float,
                   safety_range: float, movers: list[TrackedObject] | None = None,
                   prediction: PredictionParams | None = None) -> np.ndarray:
    """The safety filter of the module docstring applied to ``command`` [m/s]: the walls and
    the ``known`` circles (K, 3) within ``safety_range``, and every unexplained return of the
    scan (``points``, ``unexplained``) with the approach speed of its tracked object.

    With ``movers`` (tracked objects taken to move) and ``prediction``, the command is first
    replaced by the velocity of :func:`avoid_predicted` (the movers' predicted positions: a
    velocity obstacle with a time-to-collision penalty) among those that meet the filter's
    constraints, then filtered."""
    radius = episode.robot_radius
    reach = safety_range
    rate = 1.0 / safety_time
    x, y = float(position[0]), float(position[1])
    normals: list[tuple[float, float]] = []
    bounds: list[float] = []
    width, height = float(episode.world_size[0]), float(episode.world_size[1])
    for rho, nx, ny in ((x - radius, -1.0, 0.0), (width - x - radius, 1.0, 0.0),
                        (y - radius, 0.0, -1.0), (height - y - radius, 0.0, 1.0)):
        if rho < reach:
            normals.append((nx, ny))
            bounds.append((rho - safety_clearance) * rate)
    if len(known):
        dx = known[:, 0] - x
        dy = known[:, 1] - y
        distance = np.hypot(dx, dy)
        rho = distance - known[:, 2] - radius
        for index in np.flatnonzero(rho < reach).tolist():
            scale = 1.0 / max(float(distance[index]), 1e-12)
            normals.append((float(dx[index]) * scale, float(dy[index]) * scale))
            bounds.append((float(rho[index]) - safety_clearance) * rate)
    if unexplained.any():
        velocity_of = {}
        for obj in objects:
            if obj.age >= 1:
                # the filter's full velocity once tracked over three scans, before that the
                # range rate along the line of sight
                moving = obj.velocity if obj.age >= 2 else obj.radial_speed * obj.direction
                for beam in obj.beams:
                    velocity_of[beam] = moving
        for beam in np.flatnonzero(unexplained).tolist():
            dx_b = float(points[beam, 0]) - x
            dy_b = float(points[beam, 1]) - y
            distance_b = math.hypot(dx_b, dy_b)
            rho_b = distance_b - radius
            if rho_b >= reach or distance_b < 1e-9:
                continue
            nx, ny = dx_b / distance_b, dy_b / distance_b
            bound = (rho_b - safety_clearance) * rate
            moving = velocity_of.get(beam)
            if moving is not None:
                # only an approach counts: a static object's estimate slides across the
                # line of sight, and one receding must not let the robot close in faster
                bound += min(0.0, float(moving[0]) * nx + float(moving[1]) * ny)
            normals.append((nx, ny))
            bounds.append(bound)
    if movers and prediction is not None:
        command = avoid_predicted(position, command, movers, radius, episode.max_speed,
                                  prediction, normals, bounds)
    if not normals:
        return command
    return safety_filter(command, normals, bounds, episode.max_speed)


def time_to_collision(position: np.ndarray, velocities: np.ndarray, centers: np.ndarray,
                      mover_velocities: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Time [s] until the robot at ``position`` moving at each of ``velocities`` (C, 2) first
    comes within ``radii`` (M,) of each mover's centre (M, 2) moving at ``mover_velocities``
    (M, 2), all at constant velocity: (C, M); 0 when within already, ``inf`` when never.

    With ``d = c - p`` and ``w = v - u``, the first root of ``|d - w t| = R``."""
    ox = centers[:, 0] - position[0]  # (M,)
    oy = centers[:, 1] - position[1]
    rx = velocities[:, 0:1] - mover_velocities[None, :, 0]  # (C, M)
    ry = velocities[:, 1:2] - mover_velocities[None, :, 1]
    a = rx * rx + ry * ry
    b = rx * ox[None, :] + ry * oy[None, :]
    c = ox * ox + oy * oy - radii * radii  # (M,)
    discriminant = b * b - a * c[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        root = (b - np.sqrt(np.maximum(discriminant, 0.0))) / a
    hit = (discriminant >= 0.0) & (b > 0.0) & (a > 1e-12)
    ttc = np.where(hit, np.maximum(root, 0.0), math.inf)
    return np.where(c[None, :] <= 0.0, 0.0, ttc)


@functools.lru_cache(maxsize=4)
def _candidate_velocities(speed_samples: int, direction_samples: int) -> np.ndarray:
    """Unit-speed candidates: rings of speeds over [0, 1] times evenly spread directions
    (zero once), (1 + (speed_samples - 1) direction_samples, 2)."""
    angles = 2.0 * math.pi * np.arange(direction_samples) / direction_samples
    ring = np.column_stack((np.cos(angles), np.sin(angles)))
    speeds = np.linspace(0.0, 1.0, speed_samples)[1:]
    grid = np.concatenate([np.zeros((1, 2))] + [speed * ring for speed in speeds])
    grid.setflags(write=False)
    return grid


def mover_disks(position: np.ndarray, movers: list[TrackedObject]
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each mover's centre (M, 2) [m], velocity (M, 2) [m/s], radius (M,) [m] (the distance
    from its nearest return to the tracked centre, between 0.1 m and 0.5 m) and velocity
    standard deviation (M,) [m/s]."""
    rows = []
    for obj in movers:
        center = obj.nearest if obj.center is None else obj.center
        velocity = obj.velocity
        rows.append((float(center[0]), float(center[1]), float(velocity[0]),
                     float(velocity[1]), float(obj.nearest[0]), float(obj.nearest[1]),
                     obj.velocity_std))
    table = np.array(rows, dtype=np.float64).reshape(-1, 7)
    centers = table[:, 0:2]
    radii = np.clip(np.hypot(table[:, 0] - table[:, 4], table[:, 1] - table[:, 5]), 0.1, 0.5)
    return centers, table[:, 2:4], radii, table[:, 6]


def _meets_any(position: np.ndarray, command: np.ndarray, movers: list[TrackedObject],
               robot_radius: float, params: PredictionParams) -> bool:
    """Whether ``command`` meets any mover's predicted disk within the horizon (the test of
    :func:`avoid_predicted`, one mover at a time; its disks as :func:`mover_disks` makes
    them)."""
    px, py = float(position[0]), float(position[1])
    vx, vy = float(command[0]), float(command[1])
    for obj in movers:
        center = obj.nearest if obj.center is None else obj.center
        cx, cy = float(center[0]), float(center[1])
        body = min(max(math.hypot(cx - float(obj.nearest[0]), cy - float(obj.nearest[1])),
                       0.1), 0.5)
        radius = (robot_radius + body + params.margin
                  + params.uncertainty * obj.velocity_std * params.horizon * 0.5)
        velocity = obj.velocity
        rx, ry = vx - float(velocity[0]), vy - float(velocity[1])
        ox, oy = cx - px, cy - py
        c = ox * ox + oy * oy - radius * radius
        if c <= 0.0:
            return True
        a = rx * rx + ry * ry
        b = rx * ox + ry * oy
        if b <= 0.0 or a <= 1e-12:
            continue
        discriminant = b * b - a * c
        if discriminant >= 0.0 and (b - math.sqrt(discriminant)) / a < params.horizon:
            return True
    return False


def avoid_predicted(position: np.ndarray, command: np.ndarray, movers: list[TrackedObject],
                    robot_radius: float, max_speed: float, params: PredictionParams,
                    normals: list[tuple[float, float]] | None = None,
                    bounds: list[float] | None = None) -> np.ndarray:
    """The command [m/s], or, when it would meet a mover's predicted disk within the
    horizon, the candidate velocity that minimises ``|v - command| + w / ttc(v)`` (the
    sampling form of the reciprocal velocity obstacle, van den Berg, Lin and Manocha, ICRA
    2008, with the movers not reciprocating: they do not see the robot). The movers move on
    at their tracked velocities; ``ttc`` is the time to the first contact of the robot's
    disk with a mover's grown by ``margin`` plus ``uncertainty`` velocity standard
    deviations times half the horizon, capped at the horizon (no penalty beyond).
    Candidates are rings of speeds and directions (stopping among them: *wait*), the command
    and its slower copies (*yield*); those that break a half-plane ``v . n_i <= b_i`` of the
    safety filter (walls, known circles, sensed returns) are left out while any meets them.
    The result passes the filter after."""
    command = np.asarray(command, dtype=np.float64)
    if not _meets_any(position, command, movers, robot_radius, params):
        return command  # the common case, in plain floats (per-step cost)
    centers, velocities, radii, spread = mover_disks(position, movers)
    distance = np.hypot(*(centers - position[None, :]).T)
    # only the movers that could be met within the horizon at all
    closing = max_speed + np.hypot(velocities[:, 0], velocities[:, 1])
    reach = robot_radius + radii + params.margin + (closing + params.uncertainty * spread) \
        * params.horizon
    near = distance <= reach
    if not near.any():
        return command
    centers, velocities, spread = centers[near], velocities[near], spread[near]
    grown = robot_radius + radii[near] + params.margin
    # the uncertainty's share of the margin at half the horizon, for every candidate alike
    radii_t = grown + params.uncertainty * spread * params.horizon * 0.5
    if float(time_to_collision(position, command[None, :], centers, velocities,
                               radii_t).min()) >= params.horizon:
        return command
    slower = command[None, :] * np.array([[1.0], [0.75], [0.5], [0.25]])
    candidates = np.concatenate((slower, max_speed * _candidate_velocities(
        params.speed_samples, params.direction_samples)))
    ttc = time_to_collision(position, candidates, centers, velocities, radii_t).min(axis=1)
    penalty = np.where(ttc >= params.horizon, 0.0,
                       params.ttc_weight / np.maximum(ttc, 1e-3))
    cost = np.hypot(*(candidates - command[None, :]).T) + penalty
    if normals:
        lines = np.array(normals)
        limits = np.array(bounds if bounds is not None else [])
        excess = (candidates @ lines.T - limits[None, :]).max(axis=1)
        ok = excess <= 1e-9
        if ok.any():
            cost = np.where(ok, cost, math.inf)
        else:
            cost = cost + 10.0 * np.maximum(excess, 0.0)
    return candidates[int(np.argmin(cost))].copy()


def manoeuvre_rollout(x: float, y: float, heading: float, speed: float, turn_rate: float,
                      targets: np.ndarray, limits: DriveLimits, dt: float, count: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Each manoeuvre of ``targets`` (C, 2), a target speed [m/s] and a heading offset [rad]
    from ``heading``, driven from the applied ``(speed, turn_rate)`` for ``count`` control steps
    inside the limits: each step the turn rate moves by at most ``max_angular_accel * dt``
    toward the fastest rate that still stops the turn at the target heading (``sqrt(2 alpha
    |e|)``), and the speed by at most ``max_linear_accel * dt`` toward the target speed times
    ``max(0, cos e)`` (a forward target waits for the turn: the unicycle controller's rule; a
    reverse one does not). Returns the positions (C, count, 2) [m] after each step and the
    first step's commands (C, 2), which lie in the one-step window (:func:`velocity_window`).

    Unlike an arc held for the whole horizon (a circle back into the mover's way for any
    ``w != 0``), a manoeuvre turns away, straightens and speeds up, as an evasion does."""
    reach_v = limits.max_linear_accel * dt
    reach_w = limits.max_angular_accel * dt
    alpha = limits.max_angular_accel
    goal = heading + targets[:, 1]
    target_v = targets[:, 0]
    forward = target_v > 0.0
    theta = np.full(len(targets), heading)
    v = np.full(len(targets), speed)
    w = np.full(len(targets), turn_rate)
    px = np.full(len(targets), x)
    py = np.full(len(targets), y)
    out = np.empty((len(targets), count, 2))
    first = np.empty((len(targets), 2))
    for index in range(count):
        error = goal - theta
        bound = np.minimum(np.sqrt(2.0 * alpha * np.abs(error)), limits.max_turn_rate)
        wish = np.clip(3.0 * error, -bound, bound)
        w = np.clip(np.clip(wish, w - reach_w, w + reach_w), -limits.max_turn_rate,
                    limits.max_turn_rate)
        want = np.where(forward, target_v * np.maximum(np.cos(error), 0.0), target_v)
        v = np.clip(np.clip(want, v - reach_v, v + reach_v), -limits.max_reverse_speed,
                    limits.max_forward_speed)
        if index == 0:
            first[:, 0], first[:, 1] = v, w
        mid = theta + 0.5 * w * dt
        px = px + v * np.cos(mid) * dt
        py = py + v * np.sin(mid) * dt
        theta = theta + w * dt
        out[:, index, 0], out[:, index, 1] = px, py
    return out, first


@functools.lru_cache(maxsize=8)
def _manoeuvre_targets(speed_samples: int, heading_samples: int, forward: float,
                       reverse: float) -> np.ndarray:
    """(C, 2) target speed [m/s] x heading offset [rad]: speeds evenly over [-reverse,
    forward] (zero among them), offsets evenly over (-pi, pi]."""
    speeds = np.unique(np.concatenate((np.linspace(-reverse, forward, speed_samples), [0.0])))
    offsets = math.pi - 2.0 * math.pi * np.arange(heading_samples) / heading_samples
    grid = np.column_stack((np.repeat(speeds, len(offsets)), np.tile(offsets, len(speeds))))
    grid.setflags(write=False)
    return grid


def avoid_predicted_drive(perception: Perception, drive: DriveCommand,
                          movers: list[TrackedObject], obstacles: np.ndarray,
                          world_size: np.ndarray, robot_radius: float, limits: DriveLimits,
                          dt: float, params: PredictionParams,
                          desired: np.ndarray | None = None,
                          samples: tuple[int, int] = (6, 16)) -> DriveCommand:
    """The differential-drive form of :func:`avoid_predicted`: ``drive``, or, when its arc
    (the command held, :func:`agents.planners.unicycle.arc_rollout`) meets a mover's
    predicted disk within the horizon, the first step of the manoeuvre
    (:func:`manoeuvre_rollout`: a target speed, forward or reverse, and a heading to turn
    to, reached inside the acceleration limits) that minimises ``|v* - v_d| / v_max + |e* -
    e_d| / pi + w / ttc`` (``v_d``, ``e_d``: the speed and the heading offset of the
    ``desired`` world velocity [m/s], or of ``drive`` without it) plus ``depth_weight`` times
    how deep it goes into a mover's grown disk and how far inside the margin it comes to the
    static ``obstacles`` (K, 3) (returns as radius 0, known circles) and the walls over
    ``horizon / 2``, among the manoeuvres that do not touch those in that time. The robot
    cannot step aside: it turns away and drives off, brakes, waits or backs off. The (v, w)
    guard checks the result after.

    :param samples: target speeds x heading offsets.
    """
    centers, velocities, radii, spread = mover_disks(perception.position, movers)
    horizon = params.drive_horizon
    x, y = float(perception.position[0]), float(perception.position[1])
    heading = float(perception.heading)
    count = max(2, round(horizon / dt))
    times = dt * np.arange(1, count + 1)
    grown = robot_radius + radii + params.margin + params.uncertainty * spread * 0.5 \
        * horizon

    def first_contact(paths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(C,) time of the first sample within a mover's grown disk (inf: none), and (C,)
        the deepest the path goes into one over the horizon [m] (0: never inside)."""
        future = centers[None, :, :] + times[:, None, None] * velocities[None, :, :]  # H,M,2
        dx = paths[:, :, None, 0] - future[None, :, :, 0]
        dy = paths[:, :, None, 1] - future[None, :, :, 1]
        depth = (grown[None, None, :] - np.sqrt(dx * dx + dy * dy)).max(axis=2)  # C, H
        inside = depth > 0.0
        return (np.where(inside.any(axis=1), times[np.argmax(inside, axis=1)], math.inf),
                np.maximum(depth.max(axis=1), 0.0))

    asked = np.array([[drive.speed, drive.turn_rate]])
    paths, _ = arc_rollout(x, y, heading, asked, times)
    if float(first_contact(paths)[0][0]) >= horizon:
        return drive
    if desired is not None and math.hypot(float(desired[0]), float(desired[1])) > 1e-9:
        want_v = min(math.hypot(float(desired[0]), float(desired[1])),
                     limits.max_forward_speed)
        want_e = wrap_angle(math.atan2(float(desired[1]), float(desired[0])) - heading)
    else:
        want_v, want_e = float(drive.speed), 0.0
    targets = np.concatenate((
        np.array([[want_v, want_e]]),
        _manoeuvre_targets(samples[0], samples[1], limits.max_forward_speed,
                           limits.max_reverse_speed)))
    paths, candidates = manoeuvre_rollout(x, y, heading, float(perception.speed),
                                          float(perception.turn_rate), targets, limits, dt,
                                          count)
    ttc, depth = first_contact(paths)
    # a robot already inside a grown disk meets it at once on every manoeuvre: the depth it
    # goes to tells those that leave from those that stay
    penalty = np.where(ttc >= horizon, 0.0,
                       params.drive_ttc_weight / np.maximum(ttc, 1e-3)) \
        + params.depth_weight * depth
    offset = np.abs((targets[:, 1] - want_e + math.pi) % (2.0 * math.pi) - math.pi)
    cost = (np.abs(targets[:, 0] - want_v) / limits.max_forward_speed + offset / math.pi
            + penalty)
    # the static world over the first half of the horizon: a manoeuvre that touches it is
    # out while any does not; one that comes closer than the margin (or than the robot is
    # now, if nearer) pays for the shortfall, as heavily as for going as deep into a mover
    early = paths[:, : max(1, count // 2)]
    width, height = float(world_size[0]), float(world_size[1])
    gap = np.minimum(np.minimum(early[..., 0], width - early[..., 0]),
                     np.minimum(early[..., 1], height - early[..., 1])).min(axis=1) \
        - robot_radius
    now = min(x, width - x, y, height - y) - robot_radius
    if len(obstacles):
        dx = early[:, :, None, 0] - obstacles[None, None, :, 0]
        dy = early[:, :, None, 1] - obstacles[None, None, :, 1]
        gaps = np.sqrt(dx * dx + dy * dy) - obstacles[None, None, :, 2] - robot_radius
        gap = np.minimum(gap, gaps.min(axis=(1, 2)))
        now = min(now, float((np.hypot(obstacles[:, 0] - x, obstacles[:, 1] - y)
                              - obstacles[:, 2] - robot_radius).min()))
    cost = cost + params.depth_weight * np.maximum(min(params.margin, now) - gap, 0.0)
    touching = gap <= 0.0
    if not touching.all():
        cost = np.where(touching, math.inf, cost)
    index = int(np.argmin(cost))
    return DriveCommand(float(candidates[index, 0]), float(candidates[index, 1]))


def predicted_movers(objects: list[TrackedObject], confirmed: np.ndarray,
                     mover_speed: float, predicted_mover_speed: float) -> list[TrackedObject]:
    """The tracked objects whose predicted motion the planner avoids: tracked over three
    scans or more, *fresh* (fewer than half of their returns on ``confirmed`` cells, (n,) per
    beam: a static obstacle's surface is confirmed within two scans, a mover's returns keep
    landing on new cells), and either closing in or receding faster than ``mover_speed``
    along the line of sight or faster than ``predicted_mover_speed`` by the filter [m/s]."""
    flags = confirmed.tolist()
    return [obj for obj in objects
            if obj.age >= 2 and 2 * sum(flags[beam] for beam in obj.beams) < len(obj.beams)
            and (obj.speed >= mover_speed or obj.full_speed >= predicted_mover_speed)]


def guard_drive(episode: EpisodeInfo, perception: Perception, drive: DriveCommand,
                points: np.ndarray, unexplained: np.ndarray, margin: float,
                obstacle_speed: float, remembered: np.ndarray | None = None) -> DriveCommand:
    """The safety filter in ``(v, w)`` (:func:`agents.planners.unicycle.arc_guard`) against
    this scan's returns (``points``, the hit point of every beam; those ``unexplained`` by the
    known map grown by ``obstacle_speed`` [m/s] along the rollout: they may move), the known
    circles, the walls and the ``remembered`` (M, 2) points of the sensed map near the robot
    (a thin wall's end seen edge-on falls between two beams of one scan, not of all)."""
    limits = episode.drive_limits
    if limits is None:
        raise RuntimeError("guard_drive: expected a diff episode, got a holonomic one")
    # the early exit (nothing within the braking path's reach), the rollout and the choice in
    # one call: numba's compiled loops where installed, the numpy path otherwise
    return guard_scan(perception.position, perception.heading, drive, perception.speed,
                      perception.turn_rate, points, perception.ranges, episode.lidar_max_range,
                      unexplained, remembered, episode.known_obstacles, episode.world_size,
                      episode.robot_radius, limits, episode.dt, margin, obstacle_speed)


class IAPFPolicy(LayeredPolicy):
    """The hybrid of section 4 (see the module docstring): the global layer of
    :mod:`agents.planners.global_layer` and the local potential field of eqs. (5)-(10).

    :param params: the parameters; ``IAPFParams()`` by default.
    """

    def __init__(self, params: IAPFParams | None = None) -> None:
        self.params = IAPFParams() if params is None else params
        super().__init__(self.params.layer_params())
        self._attraction_point: np.ndarray | None = None
        self.tracker: ObjectTracker | None = None
        self._known = np.empty((0, 3))
        self._scan_points = np.empty((0, 2))
        self._confirmed_now: np.ndarray | None = None
        self._ranges = np.empty(0)
        self._directions = np.empty((0, 2))
        self._step_share = 1.0
        self._free_space: FreeSpaceMemory | None = None
        self._moving_tracks: dict[int, int] = {}  # track id -> scans of free-space evidence

    def _on_reset(self, episode: EpisodeInfo) -> None:
        self._attraction_point = None
        self.tracker = ObjectTracker.for_lidar(episode.dt, episode.range_std)
        self._moving_tracks = {}
        self._known = episode.known_obstacles
        # the static repulsions move the robot by at most this share of its clearance per step
        self._step_share = self.params.repulsion_step_share / episode.dt
        super()._on_reset(episode)
        # the diff robot's free-space evidence of slow movers (needs a full scan of at least
        # 8 beams spread evenly, as the mapper tells)
        mapper = self.mapper
        evenly = (len(episode.lidar_angles) >= 8 and mapper is not None and mapper.uniform)
        self._free_space = (FreeSpaceMemory() if episode.is_diff and evenly
                            and self.params.prediction is not None else None)

    @property
    def attraction_point(self) -> np.ndarray | None:
        """The path point the attraction pulled toward at the last step [m] (for plots)."""
        return self._attraction_point

    @property
    def objects(self) -> list[TrackedObject]:
        """The sensed objects of the last scan, with their estimated velocities."""
        return [] if self.tracker is None else self.tracker.objects

    # -- step ---------------------------------------------------------------------------------
    def _local_command(self, perception: Perception, step: GlobalStep
                       ) -> np.ndarray | DriveCommand:
        episode, tracker = self.episode, self.tracker
        if episode is None or tracker is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        objects = tracker.update(perception.position, step.points, perception.ranges,
                                 step.unexplained)
        self._scan_points = step.points
        self._confirmed_now = None  # this scan's confirmed returns, read once (_confirmed)
        self._ranges = perception.ranges
        self._directions = perception.beam_directions
        self._attraction_point = step.target
        force = self.local_force(perception.position, step.target, objects)
        command = speed_mapping(force, episode.max_speed)
        if not episode.is_diff:
            return self.filtered(perception.position, command, step.points, step.unexplained,
                                 objects)
        # diff drive: the filtered velocity (reactive: the predictive step is taken in (v, w)
        # below) through the controller, the arc it will drive steered clear of the movers'
        # predicted disks, then checked against the scan, the known map and the walls
        p = self.params
        command = filter_command(episode, self._known, perception.position, command,
                                 step.points, step.unexplained, objects, p.safety_clearance,
                                 p.safety_time, p.safety_range)
        movers: list[TrackedObject] = []
        if p.prediction is not None and episode.drive_limits is not None:
            # slow movers too (the dynamic suite's walk at 0.2-0.5 m/s, their returns on
            # confirmed cells): the diff robot needs the early warning most
            predicted = self.predicted_movers(objects, step.points)
            movers = predicted + [obj for obj in objects
                                  if self.is_mover(obj) and all(obj is not other
                                                                for other in predicted)]
            movers += self._seen_moving(perception, step.points, step.unexplained, objects,
                                        movers)
        grid = self.grid
        may_move = self._may_move(step)
        if self._moving_tracks:
            may_move = may_move.copy()
            for obj in objects:
                if self._moving_tracks.get(obj.track_id, 0) >= SEEN_MOVING_SCANS:
                    may_move[obj.beams] = True
        remembered = None if grid is None else grid.sensed_points
        controller = self.controller
        if not movers and controller is not None:
            # the controller's command and the guard in one call (the common step)
            return controller.guarded_command_ahead(
                command, perception.heading, perception.speed, perception.turn_rate,
                perception.ranges, episode.beam_directions, episode.lidar_max_range,
                episode.robot_radius, DRIVE_MARGIN, perception.position, step.points,
                may_move, remembered, episode.known_obstacles, episode.world_size,
                p.safety_clearance, p.guard_obstacle_speed)
        drive = self.drive_of(command, perception)
        if movers and episode.drive_limits is not None and p.prediction is not None:
            drive = avoid_predicted_drive(
                perception, drive, movers, self._static_circles(perception, step, movers),
                episode.world_size, episode.robot_radius, episode.drive_limits,
                episode.dt, p.prediction, desired=command)
        return guard_drive(episode, perception, drive, step.points, may_move,
                           p.safety_clearance, p.guard_obstacle_speed, remembered)

    def _seen_moving(self, perception: Perception, points: np.ndarray,
                     unexplained: np.ndarray, objects: list[TrackedObject],
                     movers: list[TrackedObject]) -> list[TrackedObject]:
        """The tracked objects not among ``movers`` that free space shows to move
        (:mod:`agents.planners.free_space`): a return where both beams around its bearing in
        one of the last scans went on well past it, in ``SEEN_MOVING_SCANS`` scans of the
        track (then for the track's life). A mover slower than the tracker can tell from a
        static surface sliding past a driving robot, on cells the map confirms because it
        moves a few centimetres a scan, is this, and a static surface seldom: so the diff
        robot, which cannot step aside at the last moment, predicts it too. The scan is kept
        after (a scan is no evidence about itself), if it has a return the known map does not
        explain: a scan of the known map alone is skipped (no cost on a known map); an older
        scan is no likelier to see through a static surface than a recent one."""
        memory = self._free_space
        if memory is None or not unexplained.any():
            return []
        ask = [obj for obj in objects
               if obj.age >= 2 and obj.track_id >= 0 and obj.distance <= memory.reach
               and self._moving_tracks.get(obj.track_id, 0) < SEEN_MOVING_SCANS
               and all(obj is not other for other in movers)]
        if ask and len(memory):
            seen = memory.seen_through(np.concatenate([points[obj.beams] for obj in ask]))
            start = 0
            for obj in ask:
                end = start + len(obj.beams)
                if seen[start:end].any():
                    self._moving_tracks[obj.track_id] = \
                        self._moving_tracks.get(obj.track_id, 0) + 1
                start = end
        first = perception.beam_directions[0]
        memory.push(perception.position, math.atan2(float(first[1]), float(first[0])),
                    perception.ranges)
        return [obj for obj in objects
                if self._moving_tracks.get(obj.track_id, 0) >= SEEN_MOVING_SCANS
                and all(obj is not other for other in movers)]

    def _static_circles(self, perception: Perception, step: GlobalStep,
                        movers: list[TrackedObject]) -> np.ndarray:
        """(K, 3) what the predictive step keeps clear of besides the movers: the scan's
        returns within 2 m not on a mover (radius 0) and the known circles."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        hit = perception.ranges < min(2.0, episode.lidar_max_range * (1.0 - 1e-6))
        for obj in movers:
            hit[obj.beams] = False
        returns = step.points[hit]
        return np.vstack((np.column_stack((returns, np.zeros(len(returns)))), self._known))

    def _may_move(self, step: GlobalStep) -> np.ndarray:
        """The unexplained returns not on a confirmed cell: those that may be a mover's (a
        static obstacle's surface is confirmed within two scans, see :meth:`_fresh`)."""
        if self.mapper is None or not step.unexplained.any():
            return step.unexplained
        return step.unexplained & ~self._confirmed(step.points)

    def _confirmed(self, points: np.ndarray) -> np.ndarray:
        """(n,) whether each of the scan's hit ``points`` lies on a confirmed cell of the
        mapper (needs one); read once a step for this step's scan (the map does not change
        during the local planner's step)."""
        mapper = self.mapper
        if mapper is None:
            raise RuntimeError("_confirmed: expected a mapper, got none")
        if points is self._scan_points:
            if self._confirmed_now is None:
                self._confirmed_now = mapper.confirmed(mapper.grid.spec.flat_of_points(points))
            return self._confirmed_now
        return mapper.confirmed(mapper.grid.spec.flat_of_points(points))

    def local_force(self, position: np.ndarray, target: np.ndarray | None,
                    objects: list[TrackedObject]) -> np.ndarray:
        """Eq. (10) of the local field (module docstring): attraction to ``target`` (none when
        ``None``), the known map's and the sensed objects' repulsions (GNRON-scaled near the
        goal), and the dynamic repulsion of the moving objects.

        The robot's velocity in the dynamic repulsion is the one the static field asks for
        (its force read as a velocity; zero without a path), not the measured one: the env's
        robot takes each command at once, so the measured velocity is the last command, and a
        repulsion that switches off as soon as the robot turns away would chatter.

        :param objects: the scan's objects (:class:`agents.planners.tracking.ObjectTracker`).
        """
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        static = (self._static_force(position, target, objects) if target is not None
                  else np.zeros(2))
        intended = speed_mapping(static, episode.max_speed)
        p = self.params
        force_x, force_y = float(static[0]), float(static[1])
        for obj in objects:
            if self.is_mover(obj):
                push = dynamic_repulsion(position, intended, obj.nearest, obj.velocity,
                                         episode.robot_radius, p.mover_repulsion_gain,
                                         p.mover_influence, p.braking_acceleration,
                                         functools.partial(self._free_side, obj))
                force_x += float(push[0])
                force_y += float(push[1])
        return np.array((force_x, force_y))

    def _static_force(self, position: np.ndarray, target: np.ndarray,
                      objects: list[TrackedObject]) -> np.ndarray:
        """Attraction and the static repulsions (known map and sensed objects)."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        p = self.params
        radius = episode.robot_radius
        attract_x = p.attraction_gain * (float(target[0]) - float(position[0]))
        attract_y = p.attraction_gain * (float(target[1]) - float(position[1]))
        map_potential, map_push = self._map_repulsion(position)
        fresh = self._fresh(objects)
        points = np.array([obj.nearest for obj, new in zip(objects, fresh, strict=True)
                           if not new]).reshape(-1, 2)
        sensed_potential, sensed_push = repulsion(position, points, radius,
                                                  p.sensed_repulsion_gain, p.sensed_influence,
                                                  self._step_share)
        fresh_points = np.array([obj.nearest for obj, new in zip(objects, fresh, strict=True)
                                 if new]).reshape(-1, 2)
        fresh_potential, fresh_push = repulsion(position, fresh_points, radius,
                                                p.fresh_repulsion_gain, p.fresh_influence,
                                                self._step_share)
        potential = map_potential + sensed_potential
        push_x = float(map_push[0] + sensed_push[0])
        push_y = float(map_push[1] + sensed_push[1])
        if potential > 0.0:
            scale, gradient = goal_scaling(position, episode.goal, p.goal_radius)
            push_x = scale * push_x - potential * float(gradient[0])
            push_y = scale * push_y - potential * float(gradient[1])
            # the static field may slow the robot on its path, not stop it (module docstring)
            attraction = math.hypot(attract_x, attract_y)
            if attraction > 1e-12:
                ux, uy = attract_x / attraction, attract_y / attraction
                along = push_x * ux + push_y * uy
                floor = -p.map_push_back * attraction
                if along < floor:
                    push_x += (floor - along) * ux
                    push_y += (floor - along) * uy
        if fresh_potential > 0.0:
            scale, gradient = goal_scaling(position, episode.goal, p.goal_radius)
            push_x += scale * float(fresh_push[0]) - fresh_potential * float(gradient[0])
            push_y += scale * float(fresh_push[1]) - fresh_potential * float(gradient[1])
        return np.array((attract_x + push_x, attract_y + push_y))

    def _fresh(self, objects: list[TrackedObject], points: np.ndarray | None = None
               ) -> list[bool]:
        """Whether each object is *fresh*: fewer than half of its returns on confirmed cells
        (a mover's returns keep landing on new cells; a static obstacle's are confirmed within
        two scans). ``points``: the scan's hit points (this step's by default)."""
        if self.mapper is None or not objects:
            return [False] * len(objects)
        confirmed = self._confirmed(self._scan_points if points is None else points).tolist()
        return [2 * sum(confirmed[beam] for beam in obj.beams) < len(obj.beams)
                for obj in objects]

    def _free_side(self, obj: TrackedObject) -> float:
        """1 if the lidar sees at least as far to the right of the line of sight to ``obj``
        as to its left (the beams nearest to the two perpendiculars), else -1."""
        episode, ranges = self.episode, self._ranges
        if episode is None or len(ranges) == 0:
            return 1.0
        nx, ny = float(obj.direction[0]), float(obj.direction[1])
        # this scan's world-frame beams (the episode's before the first step: holonomic)
        directions = (self._directions if len(self._directions) == len(ranges)
                      else episode.beam_directions)
        right = int(np.argmax(directions @ np.array((ny, -nx))))
        left = int(np.argmax(directions @ np.array((-ny, nx))))
        return 1.0 if ranges[right] >= ranges[left] else -1.0

    def is_mover(self, obj: TrackedObject) -> bool:
        """Whether a sensed object moves: tracked over three scans or more and estimated
        faster than ``mover_speed``."""
        return obj.age >= 2 and obj.speed >= self.params.mover_speed

    def _map_repulsion(self, position: np.ndarray) -> tuple[float, np.ndarray]:
        """Eqs. (7)-(8) from the known circles and the walls, exact clearances."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        p = self.params
        gain, influence = p.map_repulsion_gain, p.map_influence
        radius = episode.robot_radius
        x, y = float(position[0]), float(position[1])
        potential = push_x = push_y = 0.0
        width, height = float(episode.world_size[0]), float(episode.world_size[1])
        cap = self._step_share
        for rho, nx, ny in ((x - radius, 1.0, 0.0), (width - x - radius, -1.0, 0.0),
                            (y - radius, 0.0, 1.0), (height - y - radius, 0.0, -1.0)):
            if rho < influence:
                rho = max(rho, MIN_CLEARANCE)
                term = 1.0 / rho - 1.0 / influence
                potential += 0.5 * gain * term * term
                magnitude = min(gain * term / (rho * rho), cap * rho)
                push_x += magnitude * nx
                push_y += magnitude * ny
        known = self._known
        if len(known):
            dx = x - known[:, 0]
            dy = y - known[:, 1]
            distance = np.hypot(dx, dy)
            rho = distance - known[:, 2] - radius
            near = np.flatnonzero(rho < influence)
            for index in near.tolist():
                clearance = max(float(rho[index]), MIN_CLEARANCE)
                term = 1.0 / clearance - 1.0 / influence
                potential += 0.5 * gain * term * term
                magnitude = min(gain * term / (clearance * clearance), cap * clearance) / max(
                    float(distance[index]), 1e-12)
                push_x += magnitude * float(dx[index])
                push_y += magnitude * float(dy[index])
        return potential, np.array((push_x, push_y))

    def filtered(self, position: np.ndarray, command: np.ndarray, points: np.ndarray,
                 unexplained: np.ndarray, objects: list[TrackedObject]) -> np.ndarray:
        """The safety filter of the module docstring applied to a command [m/s]."""
        episode = self.episode
        if episode is None:
            raise RuntimeError("expected reset(info) before predict, got no episode")
        p = self.params
        movers = self.predicted_movers(objects, points) if p.prediction is not None else None
        return filter_command(episode, self._known, position, command, points, unexplained,
                              objects, p.safety_clearance, p.safety_time, p.safety_range,
                              movers, p.prediction)

    def predicted_movers(self, objects: list[TrackedObject], points: np.ndarray
                         ) -> list[TrackedObject]:
        """The objects whose predicted motion the planner avoids (:func:`predicted_movers`
        on the mapper's confirmed cells).

        :param points: (n, 2) the scan's hit points [m].
        """
        if self.mapper is None or not objects:
            return []
        confirmed = self._confirmed(points)
        p = self.params
        return predicted_movers(objects, confirmed, p.mover_speed, p.predicted_mover_speed)
