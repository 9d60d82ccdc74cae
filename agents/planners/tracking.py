"""Movers in the lidar scan: where they are, how fast they go, estimated from the scans alone.

The planners that predict (IAPF's dynamic repulsion and its velocity-obstacle step, the safety
filter, DWA's rollout) need each obstacle's velocity; the env publishes none, so it is
estimated here from the scans alone, by one tracker shared by every planner.

Each scan's unexplained returns (those the known map does not explain: unknown and moving
obstacles) are cut into *objects*: runs of consecutive beams (cyclic) whose hit points lie
within ``join_distance`` of the previous one. An object is summarised by its nearest return
``q`` at range ``d`` along the unit vector ``n`` from the robot, and by a *centre*
measurement: the mean ``m`` of its hit points pushed ``body_radius`` farther along the line of
sight (the hit points lie on the near side of the body). One track may follow several
neighbouring objects (a person at 2 m spans two or three beams about 0.4 m apart, which the
``join_distance`` cuts in two): consecutive objects whose facing returns lie within
``join_distance`` plus the beam spacing at their range are one measurement, and every object
of it reports the track's estimate. Two neighbouring walkers closer than ``join_distance``
would make one such cluster, one track between them with a velocity wrong for both: since
every obstacle is a disk, a cluster of four returns or more that no circle fits within
``fit_tolerance`` is cut into bodies (at the place whose two sides fit circles best, a side of
three returns preferring a person-sized circle), each its own measurement.

Cost: only the unexplained beams are visited (a handful of the 32); the per-scan work is in
plain Python floats over the few objects and tracks (a DenseCrowd scan has about 7 of each),
where numpy's per-call overhead or a compiled kernel's call and the Python objects it must
still build would cost about as much as the arithmetic.

Tracks. Each track carries a constant-velocity Kalman filter of its centre (state ``(x, y,
v_x, v_y)``, the two axes independent with one shared 2 x 2 covariance: process noise a white
acceleration of ``acceleration_std``, measurement noise isotropic, ``0.04 m`` plus
``beam_share`` of the beam spacing at the object's range, since the mean of 1-3 returns on a
small body moves by up to a beam's spacing across the line of sight). A new track starts at
rest with velocity standard deviation ``initial_speed_std``. Association is greedy, nearest
pairs first, between each object's centre and each track's prediction one step on, within a
gate of ``gate`` plus three predicted position standard deviations. A track not seen coasts on
its prediction for at most ``max_missed`` scans (a small mover at 4 m falls between two of 32
beams), so it keeps its velocity when it reappears.

What is reported for each object of the scan (:class:`TrackedObject`): its returns, its
centre, the filter's velocity, its standard deviation, and the track's age (scans matched).
Along the line of sight the range rate is also filtered as before (``radial_speed``: ``u =
(d_t - d_(t-1)) / dt + v_robot . n``, zero for a static obstacle whatever the robot does),
which the dynamic repulsion's classification uses: it is immune to the centre's drift across
the line of sight as the robot passes a large static obstacle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class TrackedObject:
    """One object of the current scan.

    :param nearest: its nearest return [m].
    :param distance: the range of that return [m].
    :param radial_speed: ``u``, its estimated velocity along the line of sight [m/s]
        (negative when it closes in).
    :param beams: indices of its beams.
    :param age: scans it has been matched over (0 = first seen).
    :param direction: unit vector from the robot to ``nearest``.
    :param track_velocity: the Kalman filter's velocity [m/s], or ``None`` (built by hand:
        the velocity is then ``radial_speed * direction``).
    :param velocity_std: the filter's velocity standard deviation per axis [m/s].
    :param center: the filter's centre estimate [m] (``nearest`` when built by hand).
    :param track_id: the track's number in this episode (-1 when built by hand).
    """

    nearest: np.ndarray
    distance: float
    radial_speed: float = 0.0
    beams: list[int] = field(default_factory=list)
    age: int = 0
    direction: np.ndarray = field(default_factory=lambda: np.zeros(2))
    track_velocity: np.ndarray | None = None
    velocity_std: float = 0.0
    center: np.ndarray | None = None
    track_id: int = -1

    @property
    def velocity(self) -> np.ndarray:
        """The estimated velocity [m/s]: the filter's, else ``u n``."""
        if self.track_velocity is not None:
            return self.track_velocity
        return self.radial_speed * self.direction

    @property
    def speed(self) -> float:
        """|u| [m/s]: the speed along the line of sight."""
        return abs(self.radial_speed)

    @property
    def full_speed(self) -> float:
        """|velocity| [m/s]."""
        velocity = self.velocity
        return math.hypot(float(velocity[0]), float(velocity[1]))


@dataclass(slots=True)
class _Track:
    """A constant-velocity Kalman filter of one object's centre (the two axes share the
    covariance ``(p_pp, p_pv, p_vv)``)."""

    x: float
    y: float
    vx: float
    vy: float
    p_pp: float
    p_pv: float
    p_vv: float
    age: int = 0
    missed: int = 0
    radial_speed: float = 0.0
    distance: float = 0.0
    identity: int = 0

    def predict(self, dt: float, acceleration_var: float) -> None:
        """One step of the constant-velocity model (:meth:`ObjectTracker.update` runs the
        same arithmetic inline, its noise terms computed once)."""
        self.x += self.vx * dt
        self.y += self.vy * dt
        p_pp = self.p_pp + 2.0 * dt * self.p_pv + dt * dt * self.p_vv
        p_pv = self.p_pv + dt * self.p_vv
        self.p_pp = p_pp + 0.25 * dt ** 4 * acceleration_var
        self.p_pv = p_pv + 0.5 * dt ** 3 * acceleration_var
        self.p_vv = self.p_vv + dt * dt * acceleration_var

    def correct(self, mx: float, my: float, noise_var: float) -> None:
        """Fold in one measurement of the centre."""
        innovation_var = self.p_pp + noise_var
        gain_p = self.p_pp / innovation_var
        gain_v = self.p_pv / innovation_var
        rx, ry = mx - self.x, my - self.y
        self.x += gain_p * rx
        self.y += gain_p * ry
        self.vx += gain_v * rx
        self.vy += gain_v * ry
        p_pp, p_pv, p_vv = self.p_pp, self.p_pv, self.p_vv
        self.p_pp = (1.0 - gain_p) * p_pp
        self.p_pv = (1.0 - gain_p) * p_pv
        self.p_vv = p_vv - gain_v * p_pv


class ObjectTracker:
    """Cuts each scan's unexplained returns into objects and tracks them over scans (see the
    module docstring).

    :param dt: control step [s].
    :param join_distance: hit points of neighbouring beams closer than this belong to one
        object [m].
    :param gate: the association gate's fixed part [m] (three predicted standard deviations
        are added).
    :param blend: weight of a new measurement in the range-rate filter (0-1].
    :param max_speed: estimates are capped at this speed [m/s].
    :param body_radius: how far behind its returns an object's centre is taken to be [m] (a
        person's radius).
    :param acceleration_std: the constant-velocity model's white acceleration [m/s^2].
    :param initial_speed_std: a new track's velocity standard deviation per axis [m/s].
    :param beam_share: the centre measurement's noise across the line of sight, as a share of
        the beam spacing at the object's range.
    :param max_missed: scans a track coasts unseen before it is dropped.
    :param beam_spacing: angle between two beams [rad] (32 beams by default).
    :param fit_tolerance: a cluster of four returns or more is one body only if a circle
        (or a line) passes within this distance [m] of every return; otherwise it is cut
        into bodies (:meth:`ObjectTracker._bodies`). The env's lidar is exact (a body's
        returns lie on its circle to 1e-12 m, two walkers' 3 mm off at the least); with a
        noisy lidar raise it above the range noise (about three standard deviations), or to
        ``math.inf`` to cut nothing.
    """

    def __init__(self, dt: float, join_distance: float = 0.4, gate: float = 0.5,
                 blend: float = 0.5, max_speed: float = 2.5, body_radius: float = 0.3,
                 acceleration_std: float = 0.8, initial_speed_std: float = 1.0,
                 beam_share: float = 0.25, max_missed: int = 3,
                 beam_spacing: float = 2.0 * math.pi / 32, fit_tolerance: float = 0.002
                 ) -> None:
        for name, value in (("dt", dt), ("join_distance", join_distance), ("gate", gate),
                            ("max_speed", max_speed), ("acceleration_std", acceleration_std),
                            ("initial_speed_std", initial_speed_std),
                            ("beam_spacing", beam_spacing)):
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name}: expected a positive number, got {value}")
        for name, value in (("body_radius", body_radius), ("beam_share", beam_share)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name}: expected a number >= 0, got {value}")
        if math.isnan(fit_tolerance) or fit_tolerance < 0.0:  # inf: cut nothing
            raise ValueError(f"fit_tolerance: expected a number >= 0 (or inf), got "
                             f"{fit_tolerance}")
        if not (0.0 < blend <= 1.0):
            raise ValueError(f"blend: expected a weight in (0, 1], got {blend}")
        if isinstance(max_missed, bool) or not isinstance(max_missed, int) or max_missed < 0:
            raise ValueError(f"max_missed: expected an integer >= 0, got {max_missed!r}")
        self.dt = float(dt)
        self.join_distance = float(join_distance)
        self.gate = float(gate)
        self.blend = float(blend)
        self.max_speed = float(max_speed)
        self.body_radius = float(body_radius)
        self.acceleration_var = float(acceleration_std) ** 2
        self.initial_speed_var = float(initial_speed_std) ** 2
        self.beam_share = float(beam_share)
        self.max_missed = max_missed
        self.beam_spacing = float(beam_spacing)
        self.fit_tolerance = float(fit_tolerance)
        self.objects: list[TrackedObject] = []
        self._tracks: list[_Track] = []
        self._position: np.ndarray | None = None
        self._next_id = 0

    @classmethod
    def for_lidar(cls, dt: float, range_std: float = 0.0) -> ObjectTracker:
        """The tracker for a lidar whose ranges have noise ``range_std`` [m] (0: exact):
        ``fit_tolerance`` three standard deviations, and never under the exact lidar's
        2 mm, so that noise does not cut one body into several."""
        if not (math.isfinite(range_std) and range_std >= 0.0):
            raise ValueError(f"range_std: expected a number >= 0 [m], got {range_std}")
        return cls(dt, fit_tolerance=max(0.002, 3.0 * float(range_std)))

    def reset(self) -> None:
        """Forget every object (a new episode)."""
        self.objects = []
        self._tracks = []
        self._position = None
        self._next_id = 0

    @property
    def coasting(self) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """The tracks not seen in this scan but kept (centre [m], velocity [m/s], velocity
        standard deviation [m/s]) for those tracked over two scans or more."""
        return [(np.array((t.x, t.y)), np.array((t.vx, t.vy)), math.sqrt(t.p_vv))
                for t in self._tracks if t.missed > 0 and t.age >= 2]

    def update(self, position: np.ndarray, points: np.ndarray, ranges: np.ndarray,
               unexplained: np.ndarray) -> list[TrackedObject]:
        """Fold one scan in and return its objects.

        :param position: robot centre [m] (its displacement since the last scan is the robot's
            motion).
        :param points: (n, 2) hit point of every beam [m].
        :param ranges: (n,) [m].
        :param unexplained: (n,) the returns the known map does not explain.
        """
        x, y = float(position[0]), float(position[1])
        # only the unexplained beams are visited (a handful of the 32 in a crowd): numpy
        # picks them, the arithmetic on them stays in Python floats
        flagged: list[int] = np.flatnonzero(unexplained).tolist()
        count = len(ranges)
        if flagged:
            xs, ys = points[:, 0].tolist(), points[:, 1].tolist()
            distances: list[float] = ranges.tolist()
            groups = self._groups_of(flagged, xs, ys, count)
        else:
            xs = ys = distances = []
            groups = []
        clusters = self._clusters(groups, xs, ys, distances, count)
        groups, clusters = self._bodies(groups, clusters, xs, ys)
        # each object's nearest return
        nearest = [min(beams, key=distances.__getitem__) for beams in groups]
        measurements: list[tuple[float, float, float]] = []
        body_radius, share = self.body_radius, self.beam_share * self.beam_spacing
        for cluster in clusters:
            if len(cluster) == 1:
                beams = groups[cluster[0]]
            else:
                beams = [beam for index in cluster for beam in groups[index]]
            mx = sum([xs[b] for b in beams]) / len(beams)
            my = sum([ys[b] for b in beams]) / len(beams)
            reach = math.hypot(mx - x, my - y)
            if reach > 1e-9:
                mx += body_radius * (mx - x) / reach
                my += body_radius * (my - y) / reach
            sigma = 0.04 + share * reach
            measurements.append((mx, my, sigma * sigma))
        moved = ((0.0, 0.0) if self._position is None
                 else (x - float(self._position[0]), y - float(self._position[1])))
        current = self._associate(x, y, groups, nearest, clusters, measurements, moved,
                                  xs, ys, distances)
        self._position = np.array((x, y))
        self.objects = current
        return current

    def _clusters(self, groups: list[list[int]], xs: list[float], ys: list[float],
                  distances: list[float], count: int) -> list[list[int]]:
        """The objects one track follows: consecutive objects (neighbouring beams) whose
        facing returns lie within ``join_distance`` plus the beam spacing at their range (a
        person at 2 m spans two or three beams about 0.4 m apart, which cut it in two)."""
        if not groups:
            return []
        clusters: list[list[int]] = [[0]]
        spacing, join = self.beam_spacing, self.join_distance

        def close(a: int, b: int) -> bool:
            last, first = groups[a][-1], groups[b][0]
            if (first - last) % count != 1:
                return False
            limit = join + spacing * max(distances[last], distances[first])
            return (xs[last] - xs[first]) ** 2 + (ys[last] - ys[first]) ** 2 <= limit * limit

        for index in range(1, len(groups)):
            if close(index - 1, index):
                clusters[-1].append(index)
            else:
                clusters.append([index])
        if len(clusters) > 1 and close(len(groups) - 1, 0):
            clusters[0] = clusters.pop() + clusters[0]
        return clusters

    def _bodies(self, groups: list[list[int]], clusters: list[list[int]], xs: list[float],
                ys: list[float]) -> tuple[list[list[int]], list[list[int]]]:
        """The clusters cut into bodies, and the objects cut where a body starts inside one.

        Neighbouring walkers closer than ``join_distance`` make one run of returns (and runs
        close enough make one cluster), which one track would follow with a velocity wrong
        for both (the collisions of IAPF on Crowd). Every obstacle of the env is a disk, so
        a cluster of four returns or more that no circle fits within ``fit_tolerance`` is
        more than one body and is cut (:meth:`_cut`); a body of any size stays whole.
        """
        starts: set[int] = set()  # the beams that start a body inside a cluster
        for cluster in clusters:
            beams = (groups[cluster[0]] if len(cluster) == 1
                     else [beam for index in cluster for beam in groups[index]])
            if len(beams) >= 4:
                self._cut(beams, xs, ys, starts)
        if not starts:
            return groups, clusters
        pieces: list[list[int]] = []  # each group's objects after the cuts, in scan order
        new_groups: list[list[int]] = []
        for beams in groups:
            begin, own = 0, []
            for k in range(1, len(beams)):
                if beams[k] in starts:
                    own.append(len(new_groups))
                    new_groups.append(beams[begin:k])
                    begin = k
            own.append(len(new_groups))
            new_groups.append(beams[begin:])
            pieces.append(own)
        new_clusters: list[list[int]] = []
        for cluster in clusters:
            body: list[int] = []
            for index in cluster:
                for piece in pieces[index]:
                    if body and new_groups[piece][0] in starts:
                        new_clusters.append(body)
                        body = []
                    body.append(piece)
            new_clusters.append(body)
        return new_groups, new_clusters

    def _cut(self, beams: list[int], xs: list[float], ys: list[float], starts: set[int]
             ) -> None:
        """Cut the returns ``beams`` (in scan order) into bodies, adding the first beam of
        each body but the first to ``starts``. Where no circle fits them within
        ``fit_tolerance`` they are cut in two at the place whose sides fit best: first the
        sides' misfits beyond the tolerance (fewer than four returns always fit), then the
        most returns in sides of four or more (on a circle checked), then the misfits plus,
        for a side of three returns, how far the radius of the circle through them is from
        ``body_radius`` (three returns of one person lie on a person-sized circle), then the
        widest gap between the neighbouring returns; then each side in turn."""
        if len(beams) < 4:
            return
        tolerance = self.fit_tolerance
        if _circle_misfit(beams, xs, ys) <= tolerance:
            return
        best: tuple[float, int, float, float] | None = None
        place = 1
        for k in range(1, len(beams)):
            left, right = beams[:k], beams[k:]
            misfits = _circle_misfit(left, xs, ys), _circle_misfit(right, xs, ys)
            excess = max(0.0, misfits[0] - tolerance) + max(0.0, misfits[1] - tolerance)
            # three returns fit a circle always, but one of a person's size only if they
            # are one person's
            odd = sum(abs(_circumradius(side, xs, ys) - self.body_radius)
                      for side in (left, right) if len(side) == 3)
            # the returns on a circle checked (a side of four or more)
            checked = sum(len(side) for side in (left, right) if len(side) >= 4)
            a, b = beams[k - 1], beams[k]
            key = (excess, -checked, misfits[0] + misfits[1] + odd,
                   -((xs[a] - xs[b]) ** 2 + (ys[a] - ys[b]) ** 2))
            if best is None or key < best:
                best, place = key, k
        starts.add(beams[place])
        self._cut(beams[:place], xs, ys, starts)
        self._cut(beams[place:], xs, ys, starts)

    def _groups(self, points: np.ndarray, unexplained: np.ndarray) -> list[list[int]]:
        """Runs of consecutive unexplained beams (cyclic) with close hit points."""
        flagged: list[int] = np.flatnonzero(unexplained).tolist()
        if not flagged:
            return []
        return self._groups_of(flagged, points[:, 0].tolist(), points[:, 1].tolist(),
                               len(unexplained))

    def _groups_of(self, flagged: list[int], xs: list[float], ys: list[float], count: int
                   ) -> list[list[int]]:
        """:meth:`_groups` from the unexplained beams' indices ``flagged`` (ascending, not
        empty) of ``count``: a beam continues the run of its predecessor when that one is
        unexplained too and their hit points lie within ``join_distance``. The runs are
        listed from the first beam (lowest index) that continues none, so that no run is
        cut by the wrap-around; every beam continuing its predecessor is one run all
        round."""
        join2 = self.join_distance ** 2
        links: list[bool] = []
        previous = flagged[-1]
        for index in flagged:
            links.append(previous == (index - 1) % count
                         and (xs[previous] - xs[index]) ** 2
                         + (ys[previous] - ys[index]) ** 2 <= join2)
            previous = index
        if False not in links:  # (every beam unexplained) one object all round
            return [list(range(count))]
        first = links.index(False)
        size = len(flagged)
        groups: list[list[int]] = []
        for step in range(first, first + size):
            k = step - size if step >= size else step
            if links[k] and groups:
                groups[-1].append(flagged[k])
            else:
                groups.append([flagged[k]])
        return groups

    def _associate(self, x: float, y: float, groups: list[list[int]], nearest: list[int],
                   clusters: list[list[int]], measurements: list[tuple[float, float, float]],
                   moved: tuple[float, float], xs: list[float], ys: list[float],
                   distances: list[float]) -> list[TrackedObject]:
        """Predict every track one step, match the scan's clusters to them (greedy, nearest
        pairs first, gated), correct the matched, start tracks for the rest, drop the lost;
        the scan's objects (one per group, in scan order) with their tracks' estimates.

        :param x, y: the robot's position [m].
        :param nearest: each group's nearest beam.
        :param moved: the robot's displacement since the previous scan [m].
        """
        dt = self.dt
        tracks = self._tracks
        # the constant-velocity prediction (:meth:`_Track.predict`, inline)
        var = self.acceleration_var
        two_dt, dt2 = 2.0 * dt, dt * dt
        q_pp, q_pv, q_vv = 0.25 * dt ** 4 * var, 0.5 * dt ** 3 * var, dt * dt * var
        for track in tracks:
            track.x += track.vx * dt
            track.y += track.vy * dt
            p_pv, p_vv = track.p_pv, track.p_vv
            track.p_pp = track.p_pp + two_dt * p_pv + dt2 * p_vv + q_pp
            track.p_pv = p_pv + dt * p_vv + q_pv
            track.p_vv = p_vv + q_vv
        matched: dict[int, int] = {}
        used: set[int] = set()
        if tracks and measurements:
            pairs = []
            hypot, gate0 = math.hypot, self.gate
            gates = [(track.x, track.y, gate0 + 3.0 * math.sqrt(track.p_pp))
                     for track in tracks]
            for i, (mx, my, _) in enumerate(measurements):
                for j, (tx, ty, gate) in enumerate(gates):
                    dx, dy = mx - tx, my - ty
                    if -gate <= dx <= gate and -gate <= dy <= gate:
                        distance = hypot(dx, dy)
                        if distance <= gate:
                            pairs.append((distance, i, j))
            pairs.sort()
            for _, i, j in pairs:
                if i in matched or j in used:
                    continue
                matched[i] = j
                used.add(j)
        cap = self.max_speed
        kept: list[_Track] = []
        max_missed = self.max_missed
        for j, track in enumerate(tracks):
            if j not in used:
                track.missed += 1
                if track.missed <= max_missed:
                    kept.append(track)
        blend = self.blend
        current: list[TrackedObject | None] = [None] * len(groups)
        for i, (cluster, (mx, my, noise_var)) in enumerate(zip(clusters, measurements,
                                                               strict=True)):
            # the cluster's nearest object (the first of equals)
            first = cluster[0]
            for index in cluster:
                if distances[nearest[index]] < distances[nearest[first]]:
                    first = index
            distance = distances[nearest[first]]
            j = matched.get(i)
            if j is None:
                track = _Track(mx, my, 0.0, 0.0, noise_var, 0.0, self.initial_speed_var,
                               identity=self._next_id)
                self._next_id += 1
            else:
                track = tracks[j]
                track.correct(mx, my, noise_var)
                speed = math.hypot(track.vx, track.vy)
                if speed > cap:
                    track.vx *= cap / speed
                    track.vy *= cap / speed
                if track.missed == 0:
                    # u = d-dot + v_robot . n, the robot's velocity from its displacement
                    beam = nearest[first]
                    scale = 1.0 / max(distance, 1e-9)
                    approach = (moved[0] * ((xs[beam] - x) * scale)
                                + moved[1] * ((ys[beam] - y) * scale))
                    measured = (distance - track.distance + approach) / dt
                    radial = (1.0 - blend) * track.radial_speed + blend * measured
                    track.radial_speed = max(-cap, min(cap, radial))
                track.age += 1
                track.missed = 0
            track.distance = distance
            kept.append(track)
            velocity_std = math.sqrt(track.p_vv)
            for index in cluster:
                beam = nearest[index]
                qx, qy, d = xs[beam], ys[beam], distances[beam]
                scale = 1.0 / max(d, 1e-9)
                current[index] = TrackedObject(
                    np.array((qx, qy)), d, track.radial_speed, groups[index], track.age,
                    np.array(((qx - x) * scale, (qy - y) * scale)),
                    np.array((track.vx, track.vy)), velocity_std,
                    np.array((track.x, track.y)), track.identity)
        self._tracks = kept
        return current  # type: ignore[return-value]  (every group is in one cluster)


def _circle_misfit(beams: list[int], xs: list[float], ys: list[float]) -> float:
    """The largest distance [m] of the returns ``beams`` from the circle fitted to them
    (Kasa's algebraic fit, about their mean: exact for returns on one circle), or from their
    line where they are collinear; 0 for three returns or fewer (a circle passes through any
    three)."""
    count = len(beams)
    if count < 4:
        return 0.0
    px = [xs[b] for b in beams]
    py = [ys[b] for b in beams]
    mx, my = sum(px) / count, sum(py) / count
    u = [x - mx for x in px]
    v = [y - my for y in py]
    suu = sum([a * a for a in u])
    svv = sum([b * b for b in v])
    suv = sum([a * b for a, b in zip(u, v, strict=True)])
    spread = suu + svv
    det = suu * svv - suv * suv
    if det <= 1e-12 * spread * spread:
        # collinear: the distance from the principal axis
        angle = 0.5 * math.atan2(2.0 * suv, suu - svv)
        nx, ny = -math.sin(angle), math.cos(angle)
        return max([abs(nx * a + ny * b) for a, b in zip(u, v, strict=True)])
    squares = [a * a + b * b for a, b in zip(u, v, strict=True)]
    su = sum([a * q for a, q in zip(u, squares, strict=True)])
    sv = sum([b * q for b, q in zip(v, squares, strict=True)])
    cx = (su * svv - sv * suv) / (2.0 * det)
    cy = (sv * suu - su * suv) / (2.0 * det)
    radius = math.sqrt(cx * cx + cy * cy + spread / count)
    return max([abs(math.hypot(a - cx, b - cy) - radius) for a, b in zip(u, v, strict=True)])


def _circumradius(beams: list[int], xs: list[float], ys: list[float]) -> float:
    """The radius [m] of the circle through the three returns ``beams`` (infinite where they
    are collinear)."""
    a, b, c = beams
    ab = math.hypot(xs[a] - xs[b], ys[a] - ys[b])
    bc = math.hypot(xs[b] - xs[c], ys[b] - ys[c])
    ca = math.hypot(xs[c] - xs[a], ys[c] - ys[a])
    cross = abs((xs[b] - xs[a]) * (ys[c] - ys[a]) - (ys[b] - ys[a]) * (xs[c] - xs[a]))
    return math.inf if cross <= 1e-12 else ab * bc * ca / (2.0 * cross)


def return_motion(objects: list[TrackedObject], count: int, confirmed: np.ndarray | None,
                  min_age: int = 2, static_speed: float = 0.15,
                  untracked_speed: float = 0.5, uncertainty: float = 1.0,
                  floor: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How each of a scan's ``count`` returns is predicted to move, from the tracker's
    objects: ``(velocities (n, 2) [m/s], growth (n,) [m/s], static (n,) bool)``.

    - an object tracked over ``min_age`` scans or more whose returns are mostly on
      ``confirmed`` cells (the mapper's: a static surface is hit scan after scan) and whose
      range rate is below ``static_speed`` is static: velocity 0, no growth;
    - another object tracked that long moves at its filter's velocity, grown by
      ``uncertainty`` times the filter's velocity standard deviation (at least ``floor``, at
      most ``untracked_speed``) per second;
    - a return of an object seen for fewer scans, or of none, is not yet measured: velocity
      0, grown by ``untracked_speed`` (the worst case the planners assumed before tracking).

    Returns not in any object (explained by the known map, or no return) get velocity 0 and
    growth ``untracked_speed``; the caller picks the returns it predicts.
    """
    velocities = np.zeros((count, 2))
    growth = np.full(count, float(untracked_speed))
    static = np.zeros(count, dtype=bool)
    flags = None if confirmed is None else confirmed.tolist()
    for obj in objects:
        if obj.age < min_age or not obj.beams:
            continue
        beams = obj.beams
        if flags is not None and obj.speed < static_speed and \
                2 * sum(flags[beam] for beam in beams) >= len(beams):
            growth[beams] = 0.0
            static[beams] = True
            continue
        velocities[beams] = obj.velocity
        growth[beams] = min(max(floor, uncertainty * obj.velocity_std), untracked_speed)
    return velocities, growth, static
