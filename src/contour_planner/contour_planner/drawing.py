"""From a drawing (DXF, SVG) to a programmed path: curves to lines and arcs within a
chord tolerance, pieces chained end to start, chains joined by rapids. No ROS.

``fit_lines_and_arcs(points, tolerance)``
    Lines and circular arcs through a dense polyline of samples of a smooth curve, greedy:
    from sample i, the farthest sample j such that the arc through samples i, (i+j)/2 and j
    (a line when they are collinear) passes within ``tolerance`` of every sample between
    and of the middle of every chord between (exact point-to-arc distance: where an arc
    bulges most from the sampled polyline). Each primitive starts and ends on a sample, so
    the chain is continuous; with samples whose own chord error is e_s, the curve lies
    within about tolerance + e_s of the primitives.
``chain_pieces(pieces, start)``
    Greedy nearest: from ``start`` (the origin for a DXF drawing), the piece with the
    endpoint nearest the current point is taken (reversed when its end is the nearer),
    then the chain is extended at its end, and then at its start, by pieces whose endpoint
    lies within ``CHAIN_TOLERANCE``; then the next chain begins at the piece nearest the
    chain's end. A gap between joined pieces (at most ``CHAIN_TOLERANCE``) becomes a short
    feed line.
``programmed_path(name, chains, feed)``
    The chains in their order, joined by rapid lines.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from contour_planner.contours import Arc, Line, Primitive
from contour_planner.programmed import Move, ProgrammedPath, ToolpathError, primitive_end, primitive_start

CHAIN_TOLERANCE = 1e-6          # [m]: endpoints closer than this are one point of a chain
JOIN_GAP = 1e-12                # [m]: a gap below this needs no bridging line
STRAIGHT = 1e-9                 # relative: |cross| below this times the span^2 is collinear


def reverse(primitive: Primitive) -> Primitive:
    """The same line or arc run the other way."""
    if isinstance(primitive, Line):
        return Line(primitive.end, primitive.start)
    return Arc(primitive.centre, primitive.radius, primitive.phi_end, primitive.phi_start)


def arc_through(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> Primitive:
    """The arc from ``a`` through ``b`` to ``c`` (the circumcircle's arc; a line from a
    to c when the three points are collinear)."""
    ab, ac = b - a, c - a
    cross = ab[0] * ac[1] - ab[1] * ac[0]
    span = float(np.dot(ac, ac))
    if abs(cross) <= STRAIGHT * max(span, float(np.dot(ab, ab))):
        return Line((float(a[0]), float(a[1])), (float(c[0]), float(c[1])))
    # circumcentre: a + (|ab|^2 (ac x z) - |ac|^2 (ab x z)) / (2 ab x ac), z the normal
    ab2, ac2 = float(np.dot(ab, ab)), span
    ux = (ac[1] * ab2 - ab[1] * ac2) / (2.0 * cross)
    uy = (ab[0] * ac2 - ac[0] * ab2) / (2.0 * cross)
    centre = (float(a[0] + ux), float(a[1] + uy))
    radius = math.hypot(ux, uy)
    phi_a = math.atan2(a[1] - centre[1], a[0] - centre[0])
    phi_c = math.atan2(c[1] - centre[1], c[0] - centre[0])
    if cross > 0.0:       # a -> b -> c turns left: counter-clockwise
        sweep = (phi_c - phi_a) % (2.0 * math.pi)
        return Arc(centre, radius, phi_a, phi_a + sweep)
    sweep = (phi_a - phi_c) % (2.0 * math.pi)
    return Arc(centre, radius, phi_a, phi_a - sweep)


def _fits(points: np.ndarray, i: int, j: int, tolerance: float) -> Primitive | None:
    primitive = arc_through(points[i], points[(i + j) // 2], points[j])
    if isinstance(primitive, Arc) and primitive.sweep > 1.5 * math.pi:
        return None
    if primitive.length <= 0.0:
        return None
    if j - i > 1:
        covered = points[i:j + 1]
        middles = 0.5 * (covered[1:] + covered[:-1])
        if max(primitive.distance(covered[1:-1]).max(), primitive.distance(middles).max()) \
                > tolerance:
            return None
    return primitive


def fit_lines_and_arcs(points: np.ndarray, tolerance: float) -> list[Primitive]:
    """Lines and arcs through the polyline ``points`` (n, 2), each within ``tolerance`` of
    the samples it covers, starting on ``points[0]`` and ending on ``points[-1]``
    (greedy: exponential then binary search for the farthest end that fits)."""
    points = np.asarray(points, dtype=float)
    keep = np.concatenate(([True], np.linalg.norm(np.diff(points, axis=0), axis=1) > JOIN_GAP))
    points = points[keep]
    out: list[Primitive] = []
    i, last = 0, len(points) - 1
    while i < last:
        best_j, best = i + 1, _fits(points, i, i + 1, tolerance)
        step = 2
        while i + step <= last:
            candidate = _fits(points, i, i + step, tolerance)
            if candidate is None:
                break
            best_j, best = i + step, candidate
            step *= 2
        low, high = best_j, min(i + step, last + 1)      # best_j fits, high does not (or past)
        while high - low > 1:
            mid = (low + high) // 2
            candidate = _fits(points, i, mid, tolerance)
            if candidate is None:
                high = mid
            else:
                low, best = mid, candidate
        best_j = low
        if best is None:                                  # two samples always make a line
            best = Line(tuple(points[i]), tuple(points[i + 1]))
        out.append(best)
        i = best_j
    return out


def sample_curve(point: Callable[[float], complex | np.ndarray], tolerance: float,
                 minimum: int = 8, depth: int = 24) -> np.ndarray:
    """Samples of the curve ``point(t)``, t in [0, 1], fine enough that the midpoint of
    each sampled interval lies within ``tolerance`` of its chord (adaptive bisection from
    ``minimum`` equal intervals)."""
    def xy(t):
        p = point(t)
        return np.array([p.real, p.imag]) if isinstance(p, complex) else np.asarray(p, float)

    ts = list(np.linspace(0.0, 1.0, minimum + 1))
    out = [xy(ts[0])]
    stack = [(ts[k], ts[k + 1], xy(ts[k]), xy(ts[k + 1]), 0) for k in range(minimum)][::-1]
    while stack:
        t0, t1, p0, p1, level = stack.pop()
        tm = 0.5 * (t0 + t1)
        pm = xy(tm)
        chord = p1 - p0
        norm = float(np.hypot(*chord))
        if norm > 0.0:
            deviation = abs(chord[0] * (pm[1] - p0[1]) - chord[1] * (pm[0] - p0[0])) / norm
        else:
            deviation = float(np.hypot(*(pm - p0)))
        if deviation > tolerance and level < depth:
            stack.append((tm, t1, pm, p1, level + 1))
            stack.append((t0, tm, p0, pm, level + 1))
        else:
            out.append(p1)
    return np.array(out)


class Piece:
    """A continuous run of primitives from one entity or subpath, with its ``source``."""

    def __init__(self, primitives: list[Primitive], source: str):
        self.primitives = primitives
        self.source = source

    @property
    def start(self) -> np.ndarray:
        return primitive_start(self.primitives[0])

    @property
    def end(self) -> np.ndarray:
        return primitive_end(self.primitives[-1])

    def reversed(self) -> Piece:
        return Piece([reverse(p) for p in reversed(self.primitives)], self.source)


def chain_pieces(pieces: list[Piece], start=(0.0, 0.0)) -> list[list[Piece]]:
    """Chains of pieces, greedy nearest from ``start`` (module docstring)."""
    pieces = [p for p in pieces if p.primitives]
    unused = list(range(len(pieces)))
    position = np.asarray(start, dtype=float)
    chains = []

    def nearest(point, within=math.inf):
        best, best_distance, flip = None, within, False
        for k in unused:
            for end_is_near, end in ((False, pieces[k].start), (True, pieces[k].end)):
                distance = float(np.linalg.norm(end - point))
                if distance < best_distance or (best is None and distance == within):
                    best, best_distance, flip = k, distance, end_is_near
        return best, flip

    while unused:
        k, flip = nearest(position)
        unused.remove(k)
        chain = [pieces[k].reversed() if flip else pieces[k]]
        while unused and np.linalg.norm(chain[-1].end - chain[0].start) > CHAIN_TOLERANCE:
            k, flip = nearest(chain[-1].end, CHAIN_TOLERANCE)
            if k is None:
                break
            unused.remove(k)
            chain.append(pieces[k].reversed() if flip else pieces[k])
        while unused and np.linalg.norm(chain[-1].end - chain[0].start) > CHAIN_TOLERANCE:
            k, flip = nearest(chain[0].start, CHAIN_TOLERANCE)
            if k is None:
                break
            unused.remove(k)
            # a piece whose start meets the chain's start is run reversed, in front
            chain.insert(0, pieces[k] if flip else pieces[k].reversed())
        chains.append(chain)
        position = chain[-1].end
    return chains


def programmed_path(name: str, chains: list[list[Piece]], feed: float) -> ProgrammedPath:
    """The chains in order as one programmed path: feed moves along the pieces (a gap
    within a chain bridged by a feed line), rapid lines between chains."""
    if not (math.isfinite(feed) and feed > 0.0):
        raise ToolpathError(f"feed must be positive, got {feed!r}", name)
    moves: list[Move] = []
    position = None
    for chain in chains:
        for index, piece in enumerate(chain):
            first = piece.primitives[0]
            here = primitive_start(first)
            if position is not None:
                gap = float(np.linalg.norm(here - position))
                if gap > JOIN_GAP:
                    bridge = Line((float(position[0]), float(position[1])),
                                  (float(here[0]), float(here[1])))
                    moves.append(Move(bridge, feed, rapid=index == 0, source=piece.source))
            for primitive in piece.primitives:
                moves.append(Move(primitive, feed, source=piece.source))
            position = piece.end
    if not moves:
        raise ToolpathError("the drawing has no lines or curves", name)
    return ProgrammedPath(name, tuple(moves))


__all__ = ["fit_lines_and_arcs", "sample_curve", "arc_through", "reverse", "Piece",
           "chain_pieces", "programmed_path", "CHAIN_TOLERANCE"]
