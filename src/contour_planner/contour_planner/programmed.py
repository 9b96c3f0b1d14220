"""The programmed path: moves of lines and arcs (``Move``, ``ProgrammedPath``), their exact
bounds and the exact, fast distance to them (``PathDistanceIndex``), and ``ToolpathError``.
No ROS. The readers (``gcode``, ``dxf``, ``svg``) build these; ``toolpath`` re-exports
them with the feed limits and the planned toolpath (kept apart so that ``toolpath`` can
call the readers without an import cycle).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from contour_planner.contours import Arc, Line, Primitive


class ToolpathError(ValueError):
    """A toolpath that cannot be read or planned. ``where`` names the place in the source
    (``part.nc:12``, ``gear.dxf: LINE #3``) when there is one; it starts the message."""

    def __init__(self, message: str, where: str = ""):
        super().__init__(f"{where}: {message}" if where else message)
        self.where = where


@dataclass(frozen=True)
class Move:
    """One programmed move: ``primitive`` (a Line or an Arc, metres), its programmed
    ``feed`` [m/s] (ignored for a rapid: rapids run at the axis limits), ``rapid``, and
    ``source``, where it was programmed (``part.nc:12``)."""

    primitive: Primitive
    feed: float
    rapid: bool = False
    source: str = ""


def primitive_start(primitive: Primitive) -> np.ndarray:
    return primitive.point(np.zeros(1))[0]


def primitive_end(primitive: Primitive) -> np.ndarray:
    return primitive.point(np.array([primitive.length]))[0]


def primitive_bounds(primitive: Primitive) -> tuple[float, float, float, float]:
    """Exact bounding box (xmin, ymin, xmax, ymax) of a line or an arc: an arc's box
    includes each axis extreme (angle 0, pi/2, pi, 3 pi/2) its sweep passes."""
    if isinstance(primitive, Line):
        (x0, y0), (x1, y1) = primitive.start, primitive.end
        return min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)
    points = [primitive_start(primitive), primitive_end(primitive)]
    low, high = sorted((primitive.phi_start, primitive.phi_end))
    first = math.ceil(low / (math.pi / 2))
    for k in range(first, first + 5):
        angle = k * math.pi / 2
        if angle > high:
            break
        points.append(np.asarray(primitive.centre)
                      + primitive.radius * np.array([math.cos(angle), math.sin(angle)]))
    points = np.array(points)
    return (float(points[:, 0].min()), float(points[:, 1].min()),
            float(points[:, 0].max()), float(points[:, 1].max()))


@dataclass(frozen=True)
class ProgrammedPath:
    """A named chain of moves (``name``: the file's stem). ``JOIN_TOLERANCE`` is how far
    one move's end may lie from the next one's start (a reader's rounding)."""

    name: str
    moves: tuple[Move, ...]

    JOIN_TOLERANCE = 1e-9       # [m]

    def __post_init__(self):
        if not self.moves:
            raise ToolpathError("the toolpath has no moves", self.name)
        for before, after in zip(self.moves, self.moves[1:]):
            gap = float(np.linalg.norm(primitive_end(before.primitive)
                                       - primitive_start(after.primitive)))
            if gap > self.JOIN_TOLERANCE:
                raise ToolpathError(f"move does not start where the one before ends "
                                    f"(gap {gap:.3g} m)", after.source or self.name)
        for move in self.moves:
            if not (move.rapid or (math.isfinite(move.feed) and move.feed > 0.0)):
                raise ToolpathError(f"feed must be positive, got {move.feed!r}",
                                    move.source or self.name)

    @property
    def primitives(self) -> tuple[Primitive, ...]:
        return tuple(m.primitive for m in self.moves)

    @property
    def start(self) -> np.ndarray:
        return primitive_start(self.moves[0].primitive)

    @property
    def end(self) -> np.ndarray:
        return primitive_end(self.moves[-1].primitive)

    @property
    def length(self) -> float:
        return float(sum(m.primitive.length for m in self.moves))

    def bounds(self) -> tuple[float, float, float, float]:
        """Bounding box (xmin, ymin, xmax, ymax) of the whole path [m]."""
        boxes = np.array([primitive_bounds(m.primitive) for m in self.moves])
        return (float(boxes[:, 0].min()), float(boxes[:, 1].min()),
                float(boxes[:, 2].max()), float(boxes[:, 3].max()))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Exact Euclidean distance of each row of ``points`` (x, y) to the programmed
        path: the minimum over its lines and arcs (``PathDistanceIndex``: the same value
        as the minimum over every primitive's ``distance``, found without trying them all)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        return self._distance_index.distance(points)

    @cached_property
    def _distance_index(self) -> PathDistanceIndex:
        return PathDistanceIndex(self.primitives)


class PathDistanceIndex:
    """Exact distance from points to a chain of lines and arcs, fast for many of both.

    Every primitive is sampled along its length with spacing at most h (endpoints
    included), the samples go into a k-d tree. For a point q with exact distance D_P to a
    primitive P, some sample of P lies within h/2 of P's closest point to q, so
    ``D_P >= min_{s in P} |q - s| - h/2``. The k nearest samples name candidate primitives;
    their exact distances give an upper bound D_c. Every primitive without a sample among
    the k nearest has D_P >= r_k - h/2 (r_k: the k-th nearest sample's distance), so
    D_c <= r_k - h/2 proves D_c the exact minimum. The points without that proof are
    tried again with GROWTH k (up to ``MAX_NEIGHBOURS``), the rest against every primitive.
    """

    SAMPLES_PER_PRIMITIVE = 8   # samples: about this many a primitive, at least MIN_SAMPLES
    MIN_SAMPLES = 20_000
    NEIGHBOURS = 12             # k of the first query, times GROWTH each further one
    GROWTH = 8
    MAX_NEIGHBOURS = 1024
    WORKERS = 1                 # threads of a k-d tree query
    CHUNK = 16384               # points per batch of candidate pairs (memory)

    def __init__(self, primitives):
        # scipy's k-d tree only when a distance is asked for (the node imports this module)
        from scipy.spatial import cKDTree

        count = self.count = len(primitives)
        self.is_arc = np.array([isinstance(p, Arc) for p in primitives])
        self.length = np.array([p.length for p in primitives])
        # lines: start, end, unit; arcs: centre, radius, start angle, direction, sweep
        ends = np.array([(*p.start, *p.end) if isinstance(p, Line) else (0.0,) * 4
                         for p in primitives], dtype=float).reshape(count, 4)
        arcs = np.array([(*p.centre, p.radius, p.phi_start, p.direction, p.sweep)
                         if isinstance(p, Arc) else (0.0, 0.0, 0.0, 0.0, 1.0, 0.0)
                         for p in primitives], dtype=float).reshape(count, 6)
        self.centre, self.radius = arcs[:, 0:2], arcs[:, 2]
        self.phi_start, self.direction, self.sweep = arcs[:, 3], arcs[:, 4], arcs[:, 5]
        self.start = self._points(np.arange(count), np.zeros(count), ends)
        self.end = self._points(np.arange(count), np.ones(count), ends)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.unit = np.where(self.is_arc[:, None], 0.0,
                                 (self.end - self.start) / np.maximum(self.length, 1e-300)[:, None])
        # samples: n_i along primitive i at fractions u = 0, 1/(n_i - 1), ..., 1
        total = max(self.SAMPLES_PER_PRIMITIVE * count, self.MIN_SAMPLES)
        self.spacing = max(float(self.length.sum()) / total, 1e-15)
        n = np.maximum(np.ceil(self.length / self.spacing).astype(np.int64) + 1, 3)
        self.owner = np.repeat(np.arange(count), n)
        first = np.repeat(np.cumsum(n) - n, n)
        fraction = (np.arange(self.owner.size) - first) / (n[self.owner] - 1)
        self.samples = self._points(self.owner, fraction, ends)
        self.tree = cKDTree(self.samples)

    def _points(self, index, fraction, ends):
        """Points at ``fraction`` (0..1) of the length along primitives ``index``."""
        line = ends[index, 0:2] + fraction[:, None] * (ends[index, 2:4] - ends[index, 0:2])
        phi = self.phi_start[index] + self.direction[index] * fraction * self.sweep[index]
        arc = self.centre[index] + self.radius[index][:, None] * np.column_stack(
            (np.cos(phi), np.sin(phi)))
        return np.where(self.is_arc[index][:, None], arc, line)

    def pair_distance(self, points: np.ndarray, index: np.ndarray) -> np.ndarray:
        """Exact distance of each ``points[m]`` to primitive ``index[m]`` (as the
        primitives' own ``distance``: the segment's clamped projection; the arc's
        |rho - R| inside its sweep, else the nearer end)."""
        out = np.empty(index.size)
        arcs = self.is_arc[index]
        lines = ~arcs
        if lines.any():
            q, k = points[lines], index[lines]
            rel = q - self.start[k]
            unit = self.unit[k]
            along = np.clip(rel[:, 0] * unit[:, 0] + rel[:, 1] * unit[:, 1], 0.0, self.length[k])
            out[lines] = np.hypot(rel[:, 0] - along * unit[:, 0], rel[:, 1] - along * unit[:, 1])
        if arcs.any():
            q, k = points[arcs], index[arcs]
            rel = q - self.centre[k]
            sweep = self.sweep[k]
            angle = np.mod(self.direction[k] * (np.arctan2(rel[:, 1], rel[:, 0])
                                                - self.phi_start[k]), 2.0 * math.pi)
            inside = (angle <= sweep) | (sweep >= 2.0 * math.pi - 1e-12)
            to_start, to_end = q - self.start[k], q - self.end[k]
            ends = np.minimum(np.hypot(to_start[:, 0], to_start[:, 1]),
                              np.hypot(to_end[:, 0], to_end[:, 1]))
            out[arcs] = np.where(inside, np.abs(np.hypot(rel[:, 0], rel[:, 1]) - self.radius[k]),
                                 ends)
        return out

    def _nearest_of(self, points: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Minimum exact distance of each point to its row of candidate primitives (each
        primitive once a row)."""
        candidates = np.sort(candidates, axis=1)
        first = np.ones(candidates.shape, dtype=bool)
        first[:, 1:] = candidates[:, 1:] != candidates[:, :-1]
        rows, cols = np.nonzero(first)
        distance = np.full(candidates.shape, np.inf)
        distance[rows, cols] = self.pair_distance(points[rows], candidates[rows, cols])
        return distance.min(axis=1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        out = np.empty(points.shape[0])
        for first in range(0, points.shape[0], self.CHUNK):
            block = points[first:first + self.CHUNK]
            out[first:first + self.CHUNK] = self._distance_block(block)
        return out

    def _distance_block(self, points: np.ndarray) -> np.ndarray:
        best = np.full(points.shape[0], np.inf)
        todo = np.arange(points.shape[0])
        k = self.NEIGHBOURS
        while todo.size and k <= self.MAX_NEIGHBOURS:
            k_used = min(k, self.samples.shape[0])
            radius, sample = self.tree.query(points[todo], k=k_used, workers=self.WORKERS)
            radius = radius.reshape(todo.size, k_used)
            sample = sample.reshape(todo.size, k_used)
            best[todo] = self._nearest_of(points[todo], self.owner[sample])
            if k_used == self.samples.shape[0]:
                return best                          # every sample seen: every primitive
            proven = best[todo] <= radius[:, -1] - 0.5 * self.spacing
            todo = todo[~proven]
            k *= self.GROWTH
        everything = np.arange(self.count)
        for m in todo:                               # far from the path: try every primitive
            best[m] = self.pair_distance(np.broadcast_to(points[m], (self.count, 2)),
                                         everything).min()
        return best
