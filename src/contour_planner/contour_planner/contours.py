"""The four reference contours of Table 1, their registry (``SHAPES``) and their feed profile
(design.md §5.8). No ROS.

A contour is a sequence of rest-to-rest *groups*; a group is a tangent-continuous chain
of primitives (straight lines and circular arcs). Each contour lasts ``duration`` and
then holds its end point. A group's duration T_g is proportional to its length L_g;
along the path the speed ramps up over T_r = min(ramp_time, T_g/3) as
V_c (10u^3 - 15u^4 + 6u^5), u = t/T_r, cruises at V_c = L_g/(T_g - T_r) and ramps down
symmetrically. Position, velocity and acceleration are analytic:
p = p(sigma), v = T sigma', a = kappa N sigma'^2 + T sigma'' (T tangent, kappa N the
curvature vector, sigma the arc length).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

# the name the setpoints of the approach move carry (ContourSetpoint.contour): not a contour
APPROACH_CONTOUR = "approach"


class ContourError(ValueError):
    """An unknown contour name, or a size or duration that is not positive."""


@dataclass(frozen=True)
class Line:
    """Straight segment from ``start`` to ``end`` (m)."""

    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def length(self) -> float:
        return math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1])

    def _unit(self) -> np.ndarray:
        return (np.asarray(self.end) - np.asarray(self.start)) / self.length

    def point(self, sigma: np.ndarray) -> np.ndarray:
        return np.asarray(self.start) + sigma[:, None] * self._unit()

    def tangent(self, sigma: np.ndarray) -> np.ndarray:
        return np.broadcast_to(self._unit(), (sigma.size, 2))

    def curvature_vector(self, sigma: np.ndarray) -> np.ndarray:
        return np.zeros((sigma.size, 2))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance of each row of ``points`` to the segment (to its point, if it
        has zero length)."""
        start = np.asarray(self.start)
        if self.length == 0.0:
            return np.linalg.norm(points - start, axis=1)
        unit = self._unit()
        along = np.clip((points - start) @ unit, 0.0, self.length)
        return np.linalg.norm(points - (start + along[:, None] * unit), axis=1)


@dataclass(frozen=True)
class Arc:
    """Circular arc about ``centre`` with ``radius``, angle from ``phi_start`` to
    ``phi_end`` (radians; decreasing angles run clockwise)."""

    centre: tuple[float, float]
    radius: float
    phi_start: float
    phi_end: float

    @property
    def sweep(self) -> float:
        return abs(self.phi_end - self.phi_start)

    @property
    def direction(self) -> float:
        return 1.0 if self.phi_end > self.phi_start else -1.0

    @property
    def length(self) -> float:
        return self.radius * self.sweep

    def _angle(self, sigma: np.ndarray) -> np.ndarray:
        return self.phi_start + self.direction * sigma / self.radius

    def point(self, sigma: np.ndarray) -> np.ndarray:
        phi = self._angle(sigma)
        return np.asarray(self.centre) + self.radius * np.column_stack((np.cos(phi), np.sin(phi)))

    def tangent(self, sigma: np.ndarray) -> np.ndarray:
        phi = self._angle(sigma)
        return self.direction * np.column_stack((-np.sin(phi), np.cos(phi)))

    def curvature_vector(self, sigma: np.ndarray) -> np.ndarray:
        phi = self._angle(sigma)
        return -np.column_stack((np.cos(phi), np.sin(phi))) / self.radius

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance of each row of ``points`` to the arc."""
        rel = points - np.asarray(self.centre)
        rho = np.linalg.norm(rel, axis=1)
        along = np.mod(self.direction * (np.arctan2(rel[:, 1], rel[:, 0]) - self.phi_start),
                       2.0 * math.pi)
        inside = (along <= self.sweep) | (self.sweep >= 2.0 * math.pi - 1e-12)
        ends = np.minimum(
            np.linalg.norm(points - self.point(np.zeros(1))[0], axis=1),
            np.linalg.norm(points - self.point(np.array([self.length]))[0], axis=1))
        return np.where(inside, np.abs(rho - self.radius), ends)


Primitive = Line | Arc


@dataclass(frozen=True)
class Contour:
    """A named contour: rest-to-rest groups of primitives, and its feed timing."""

    name: str
    groups: tuple[tuple[Primitive, ...], ...]
    duration: float
    ramp_time: float = 0.5

    @property
    def group_lengths(self) -> np.ndarray:
        return np.array([sum(p.length for p in g) for g in self.groups])

    @property
    def length(self) -> float:
        return float(self.group_lengths.sum())

    @property
    def group_durations(self) -> np.ndarray:
        lengths = self.group_lengths
        return self.duration * lengths / lengths.sum()

    @property
    def start(self) -> np.ndarray:
        return self.groups[0][0].point(np.zeros(1))[0]

    @property
    def end(self) -> np.ndarray:
        last = self.groups[-1][-1]
        return last.point(np.array([last.length]))[0]

    @property
    def primitives(self) -> tuple[Primitive, ...]:
        return tuple(p for g in self.groups for p in g)

    @property
    def cruise_speeds(self) -> np.ndarray:
        """V_c = L_g / (T_g - T_r) of each group [m/s] (``feed_profile``)."""
        durations = self.group_durations
        ramps = np.minimum(self.ramp_time, durations / 3.0)
        return self.group_lengths / (durations - ramps)

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Reference at times ``t`` [s]: array (len(t), 6) of x, y, vx, vy, ax, ay (SI)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, 6))
        out[:, 0:2] = self.start
        out[t >= self.duration, 0:2] = self.end
        starts = np.concatenate(([0.0], np.cumsum(self.group_durations)))
        for g, group in enumerate(self.groups):
            t0, t1 = starts[g], starts[g + 1]
            if g == len(self.groups) - 1:
                t1 = self.duration
            mask = (t >= t0) & (t < t1)
            if not mask.any():
                continue
            sigma, speed, accel = feed_profile(t[mask] - t0, t1 - t0,
                                               float(self.group_lengths[g]), self.ramp_time)
            out[mask] = _sample_group(group, sigma, speed, accel)
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance of each point (rows of x, y) to the path: the contour error."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return np.min([p.distance(points) for p in self.primitives], axis=0)


def feed_profile(tau: np.ndarray, group_duration: float, group_length: float,
                 ramp_time: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length sigma, speed sigma' and acceleration sigma'' of one rest-to-rest group.

    Quintic ramps of T_r = min(ramp_time, T_g/3): sigma' = V_c (10u^3 - 15u^4 + 6u^5),
    u = tau/T_r, cruising at V_c = L_g/(T_g - T_r); the ramp down mirrors the ramp up.
    """
    t_r = min(ramp_time, group_duration / 3.0)
    v_c = group_length / (group_duration - t_r)

    def ramp(u):
        dist = v_c * t_r * (2.5 * u**4 - 3.0 * u**5 + u**6)
        speed = v_c * (10.0 * u**3 - 15.0 * u**4 + 6.0 * u**5)
        accel = v_c / t_r * (30.0 * u**2 - 60.0 * u**3 + 30.0 * u**4)
        return dist, speed, accel

    tau = np.clip(tau, 0.0, group_duration)
    sigma = np.empty_like(tau)
    speed = np.full_like(tau, v_c)
    accel = np.zeros_like(tau)
    up = tau < t_r
    down = tau > group_duration - t_r
    cruise = ~(up | down)
    sigma[cruise] = 0.5 * v_c * t_r + v_c * (tau[cruise] - t_r)
    sigma[up], speed[up], accel[up] = ramp(tau[up] / t_r)
    d, sp, ac = ramp((group_duration - tau[down]) / t_r)
    sigma[down], speed[down], accel[down] = group_length - d, sp, -ac
    return sigma, speed, accel


def _sample_group(group, sigma, speed, accel) -> np.ndarray:
    ends = np.cumsum([p.length for p in group])
    index = np.minimum(np.searchsorted(ends, sigma, side="right"), len(group) - 1)
    out = np.empty((sigma.size, 6))
    offset = 0.0
    for k, prim in enumerate(group):
        mask = index == k
        if mask.any():
            local = np.clip(sigma[mask] - offset, 0.0, prim.length)
            tangent = prim.tangent(local)
            out[mask, 0:2] = prim.point(local)
            out[mask, 2:4] = tangent * speed[mask, None]
            out[mask, 4:6] = (prim.curvature_vector(local) * speed[mask, None] ** 2
                              + tangent * accel[mask, None])
        offset = ends[k]
    return out


def _shift(point, offset):
    return (point[0] + offset[0], point[1] + offset[1])


def star(side: float = 0.025, offset=(0.0, 0.0)) -> tuple:
    """Five straight strokes of length ``side`` from (0, 0), headings 0, 216, 72, 288, 144 deg."""
    groups, p = [], (0.0, 0.0)
    for heading in (0.0, 216.0, 72.0, 288.0, 144.0):
        a = math.radians(heading)
        q = (p[0] + side * math.cos(a), p[1] + side * math.sin(a))
        groups.append((Line(_shift(p, offset), _shift(q, offset)),))
        p = q
    return tuple(groups)


def circle(radius: float = 0.025, offset=(0.0, 0.0)) -> tuple:
    """One counter-clockwise turn of radius ``radius`` about the origin, from (radius, 0)."""
    return ((Arc(_shift((0.0, 0.0), offset), radius, 0.0, 2.0 * math.pi),),)


def four_leaf(radius: float = 0.0075, offset=(0.0, 0.0)) -> tuple:
    """Table 1's five arcs of radius R2 about (R2/sqrt 2)(+-1, +-1); origin to origin."""
    c = radius / math.sqrt(2.0)
    g1, g2, g3, g4 = (c, -c), (c, c), (-c, c), (-c, -c)
    pi = math.pi
    arcs = ((g1, 3 * pi / 4, pi / 4), (g2, -pi / 4, -5 * pi / 4), (g3, pi / 4, -3 * pi / 4),
            (g4, 3 * pi / 4, -pi / 4), (g1, -3 * pi / 4, -5 * pi / 4))
    return tuple((Arc(_shift(g, offset), radius, a, b),) for g, a, b in arcs)


def window(side: float = 0.05, corner_radius: float = 0.01, offset=(0.0, 0.0)) -> tuple:
    """Rounded square ``side`` x ``side``, clockwise from (-(side/2 - R3), -side/2), one group."""
    if not 0.0 < corner_radius < side / 2.0:
        raise ContourError(f"window corner_radius must be in (0, side/2), got {corner_radius}")
    h, w, pi = side / 2.0 - corner_radius, side / 2.0, math.pi
    sh = lambda p: _shift(p, offset)  # noqa: E731
    chain = (
        Arc(sh((-h, -h)), corner_radius, -pi / 2, -pi),
        Line(sh((-w, -h)), sh((-w, h))),
        Arc(sh((-h, h)), corner_radius, pi, pi / 2),
        Line(sh((-h, w)), sh((h, w))),
        Arc(sh((h, h)), corner_radius, pi / 2, 0.0),
        Line(sh((w, h)), sh((w, -h))),
        Arc(sh((h, -h)), corner_radius, 0.0, -pi / 2),
        Line(sh((h, -w)), sh((-h, -w))),
    )
    return (chain,)


@dataclass(frozen=True)
class SizeParameter:
    """A size of a contour, a planner parameter (``/planner``): in metres, in (1e-6, high]."""

    name: str
    default: float
    high: float
    description: str


@dataclass(frozen=True)
class Shape:
    """A contour of the registry: its name, its sizes (the first is the one the
    StartContour service's ``size`` sets) and ``groups(**sizes, offset=...)``, its groups."""

    name: str
    sizes: tuple[SizeParameter, ...]
    groups: Callable[..., tuple]


# The contours, in the order of the tables. A new contour is a function of its groups above
# and one entry here: its sizes become planner parameters (contour_planner.parameters), and
# its name a choice of /planner's ``contour``, of --contours and of the batch.
SHAPES = (
    Shape("star", (SizeParameter("star_side", 0.025, 1.0, "star side S [m]"),),
          lambda star_side, offset: star(star_side, offset)),
    Shape("circle", (SizeParameter("circle_radius", 0.025, 1.0, "circle radius R1 [m]"),),
          lambda circle_radius, offset: circle(circle_radius, offset)),
    Shape("four_leaf", (SizeParameter("four_leaf_radius", 0.0075, 1.0,
                                      "four-leaf arc radius R2 [m]"),),
          lambda four_leaf_radius, offset: four_leaf(four_leaf_radius, offset)),
    Shape("window", (SizeParameter("window_side", 0.05, 1.0, "window outer side [m]"),
                     SizeParameter("window_corner_radius", 0.01, 0.5,
                                   "window corner radius R3 [m]")),
          lambda window_side, window_corner_radius, offset: window(
              window_side, window_corner_radius, offset)),
)
SHAPE = {shape.name: shape for shape in SHAPES}
CONTOUR_NAMES = tuple(SHAPE)
SIZE_PARAMETERS = tuple(size for shape in SHAPES for size in shape.sizes)


def one_size(size: float) -> dict[str, float]:
    """The size parameters that a single ``size`` [m] sets (StartContour): the first size
    of every contour."""
    return {shape.sizes[0].name: size for shape in SHAPES}


def make_contour(name: str, duration: float = 10.0, ramp_time: float = 0.5, *,
                 offset: tuple[float, float] = (0.0, 0.0), **sizes: float) -> Contour:
    """Build a contour of ``SHAPES`` by name, with its sizes in metres (keywords named as
    the ``SIZE_PARAMETERS``, e.g. ``star_side``; the defaults for those not given)."""
    if name not in SHAPE:
        raise ContourError(f"unknown contour {name!r}; valid contours: {', '.join(CONTOUR_NAMES)}")
    values = {size.name: size.default for size in SIZE_PARAMETERS}
    unknown = sorted(set(sizes) - set(values))
    if unknown:
        raise TypeError(f"make_contour() got unknown size(s) {', '.join(unknown)}; "
                        f"known: {', '.join(values)}")
    values.update(sizes)
    for label, value in (("duration", duration), ("ramp_time", ramp_time), *values.items()):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
            raise ContourError(f"{label} must be a positive number, got {value!r}")
    shape = SHAPE[name]
    groups = shape.groups(**{size.name: values[size.name] for size in shape.sizes},
                          offset=offset)
    return Contour(name, groups, float(duration), float(ramp_time))
