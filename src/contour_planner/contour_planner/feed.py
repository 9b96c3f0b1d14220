"""Feed planning: the time law that streams a ``ProgrammedPath`` (issue 14; docs/feed_planning.md).
No ROS.

``plan_feed(path, limits, Ts)`` returns a ``Toolpath``: x, y, vx, vy, ax, ay at t = k Ts, at
rest on the path's start and end. Four steps:

1. **Corner blends** (``blend_corners``). At a tangent discontinuity between two lines of
   turning angle theta, a circular arc of radius R tangent to both replaces the corner; its
   tangent points lie d = R tan(theta/2) from the corner and its largest distance to the two
   lines (its midpoint's) is R (1 - cos(theta/2)) <= delta_b = BLEND_SHARE * corner_tolerance:
   R = delta_b / (1 - cos(theta/2)), d limited to half of each line (R = d / tan(theta/2) then).
   At a corner next to an arc (line-arc, arc-line, arc-arc), the blend is the circle tangent
   to both moves: its centre on both offsets by r towards the inside of the turn (a line's
   parallel, an arc's concentric circle of radius R -+ r), r the largest (bisection of
   log r) whose distance to the two moves is <= delta_b and whose tangent points lie in the
   halves of the moves next to the corner; a trimmed arc stays an arc. A blend takes the
   lower feed of its neighbours. Where the path reverses (theta = 180 deg) or no such
   blend exists, the reference stops exactly on the corner and dwells there (N + 1 samples)
   so that the jerk filter, too, reaches the corner at rest.
2. **Time-optimal speed along the path** (``reachable_speeds``). On an arc-length grid
   s_0..s_N, the state x = s'^2 and the control u = s'' (constant on each interval:
   x_{k+1} = x_k + 2 u_k (s_{k+1} - s_k)). At each grid point, with the unit tangent t and the
   curvature vector kappa n, the per-axis acceleration is a_i = t_i u + kappa n_i x, and
       |a_i| <= A_i,            x <= F^2, x <= (V_i / |t_i|)^2, kappa x <= a_n,max,
   F the (dilated, see 4) programmed feed. These constraints are linear in (x, u): the
   backward pass of TOPP-RA's reachability analysis gives the largest controllable x_k
   (the end at rest), the greedy forward pass the largest u_k that stays controllable:
   the time-optimal profile of this discretisation (Pham & Pham 2018, Thm. 1).
3. **Time** (``sample_time_law``). Between grid points s'' is constant, so the time of an
   interval is 2 ds / (s'_k + s'_{k+1}) and s, s', s'' are exact at every t = k Ts; the
   reference is p(s), v = t s', a = t s'' + kappa n s'^2 (contours' relations).
4. **Jerk** (``moving_average``). The same moving average of N = ceil(max_i 2 A_i / (J_i Ts))
   samples (T_f = N Ts) on x, v and a of both axes: |v_i|, |a_i| stay within bounds (an
   average of values within them), the path speed stays below the window's largest, and
   |a_i[k+1] - a_i[k]| / Ts = |a_i[k+1] - a_i[k+1-N]| / (N Ts) <= 2 A_i / T_f <= J_i. It
   moves a point of a curve by about a_n T_f^2 / 24 towards its centre (the window's second
   moment), so step 2 bounds a_n <= 24 FILTER_SHARE corner_tolerance / T_f^2. It averages
   the speeds of a window: the feed at s is the lowest programmed within a window's travel
   (v_max T_f) of s. One axis filter for both axes: per-axis lengths would delay the axes
   differently and leave a straight line.

Where it approximates: the constraints of step 2 hold at the grid points; inside an interval
on an arc the tangent turns by <= MAX_ANGLE_STEP, which ``PLANNING_MARGIN`` covers. The
filter's deviation is the second-moment estimate (exact on a circle at constant speed).
"""
from __future__ import annotations

import math

import numpy as np

from contour_planner.contours import Line
from contour_planner.toolpath import FeedLimits, ProgrammedPath, Toolpath, ToolpathError
from stage_contract.kernels import njit

BLEND_SHARE = 0.45          # share of the corner tolerance for the blend arcs' deviation
FILTER_SHARE = 0.45         # share of the corner tolerance for the jerk filter's deviation
PLANNING_MARGIN = 0.985     # the time law plans to this share of V_i and A_i (grid effects)
MAX_ANGLE_STEP = 0.005      # [rad] largest turn of the tangent over one grid interval
NODES_PER_RAMP = 60         # grid intervals over the distance of a full-speed ramp
MAX_NODES = 3_000_000       # grid size cap (the grid coarsens on longer paths)
TANGENT_ANGLE = 1e-9        # [rad] a turn below this is a tangent join (no blend, no stop)
REVERSAL_ANGLE = math.pi - 1e-6   # [rad] a turn above this is an exact stop (path reverses)
MIN_LENGTH = 1e-12          # [m] moves shorter than this are dropped
BLEND_SAMPLES = 64          # points of a blend next to an arc where its deviation is bounded
BISECTIONS = 12             # bisection steps of log r (within a decade), blends next to arcs
SCAN_DECADES = 6            # decades below the first guess searched for a valid blend radius
TANGENT_GAP = 1e-9          # largest tangent mismatch at the ends of a blend next to an arc

LINE, ARC = 0, 1


# ---------------------------------------------------------------- geometry as arrays

class Segments:
    """The blended path as arrays (one row a line or an arc), for the compiled passes.

    ``kind`` LINE/ARC; ``x0, y0`` start point; ``ux, uy`` a line's unit direction; ``cx, cy,
    radius, phi0, turn`` an arc (turn = +1 counter-clockwise, -1 clockwise); ``length``;
    ``feed`` [m/s] (inf: a rapid, only the axis limits); ``stop_after``: exact stop at its
    end; ``move`` the index of the programmed move (-1: a blend)."""

    COLUMNS = ("kind", "x0", "y0", "ux", "uy", "cx", "cy", "radius", "phi0", "turn", "length",
               "feed", "stop", "move")

    def __init__(self, table: np.ndarray):
        (self.kind, self.x0, self.y0, self.ux, self.uy, self.cx, self.cy, self.radius,
         self.phi0, self.turn, self.length, self.feed, stop, move) = np.asarray(table).T.copy()
        self.kind = self.kind.astype(np.int64)
        self.stop_after = stop > 0.5
        self.move = move.astype(np.int64)
        self.s_start = np.concatenate(([0.0], np.cumsum(self.length)[:-1]))

    def __len__(self):
        return self.kind.size


def _move_table(path: ProgrammedPath) -> np.ndarray:
    """One row (``Segments.COLUMNS``) per programmed move of positive length."""
    rows = []
    for index, move in enumerate(path.moves):
        prim = move.primitive
        feed = math.inf if move.rapid else float(move.feed)
        if isinstance(prim, Line):
            (x0, y0), (x1, y1) = prim.start, prim.end
            length = math.hypot(x1 - x0, y1 - y0)
            if length >= MIN_LENGTH:
                rows.append((LINE, x0, y0, (x1 - x0) / length, (y1 - y0) / length, 0.0, 0.0,
                             0.0, 0.0, 0.0, length, feed, 0.0, index))
        else:
            length = prim.radius * abs(prim.phi_end - prim.phi_start)
            if length >= MIN_LENGTH:
                cx, cy = prim.centre
                rows.append((ARC, cx + prim.radius * math.cos(prim.phi_start),
                             cy + prim.radius * math.sin(prim.phi_start), 0.0, 0.0, cx, cy,
                             prim.radius, prim.phi_start, prim.direction, length, feed, 0.0,
                             index))
    if not rows:
        raise ToolpathError("the toolpath has no move of positive length", path.name)
    return np.array(rows, dtype=float)


def _tangents(table: np.ndarray, at_end: bool) -> np.ndarray:
    kind, turn, radius = table[:, 0], table[:, 9], table[:, 7]
    arc = kind == ARC
    phi = table[:, 8] + np.where(arc & at_end, turn * table[:, 10] / np.where(arc, radius, 1.0),
                                 0.0)
    arc_tangent = turn[:, None] * np.column_stack((-np.sin(phi), np.cos(phi)))
    return np.where(arc[:, None], arc_tangent, table[:, 3:5])


# ---------------------------------------------------------------- blends next to arcs
#
# A move as a row of the move table: kind, x0, y0, ux, uy (a line), cx, cy, radius, phi0,
# turn (an arc), length. At a corner P between move a (in) and move b (out) of signed turn
# theta (side s = sign theta: the blend's centre is on the inside of the turn), the blend
# of radius r is the circle tangent to both: its centre Q lies on both offsets of distance
# r towards side s, a line's offset the parallel line through x0 + s r n (n = (-uy, ux)),
# an arc's the concentric circle of radius R - s turn r (R - r on its inside, R + r on its
# outside). Q is an intersection of the two offsets; it touches each move at the foot of
# Q on it (Q - s r n on a line, C + R (Q - C) / |Q - C| on a circle).

@njit(cache=True)
def _row_distance(row, px, py):
    """Distance of the point (px, py) to the move ``row`` (the segment, the arc)."""
    if row[0] == LINE:
        along = min(max((px - row[1]) * row[3] + (py - row[2]) * row[4], 0.0), row[10])
        return math.hypot(px - row[1] - along * row[3], py - row[2] - along * row[4])
    cx, cy, radius, phi0, turn = row[5], row[6], row[7], row[8], row[9]
    sweep = row[10] / radius
    rx, ry = px - cx, py - cy
    angle = (turn * (math.atan2(ry, rx) - phi0)) % (2.0 * math.pi)
    if angle <= sweep or sweep >= 2.0 * math.pi - 1e-12:
        return abs(math.hypot(rx, ry) - radius)
    phi1 = phi0 + turn * sweep
    return min(math.hypot(px - row[1], py - row[2]),
               math.hypot(px - cx - radius * math.cos(phi1), py - cy - radius * math.sin(phi1)))


@njit(cache=True)
def _line_circle(ox, oy, ux, uy, cx, cy, rho):
    """Intersections of the line o + t u (|u| = 1) with the circle |X - c| = rho:
    t = -b +- sqrt(b^2 - |w|^2 + rho^2), w = o - c, b = w.u. Returns (count, x1, y1, x2, y2)."""
    wx, wy = ox - cx, oy - cy
    b = wx * ux + wy * uy
    disc = b * b - (wx * wx + wy * wy) + rho * rho
    if disc < 0.0:
        return 0, 0.0, 0.0, 0.0, 0.0
    root = math.sqrt(disc)
    t1, t2 = -b - root, -b + root
    return 2, ox + t1 * ux, oy + t1 * uy, ox + t2 * ux, oy + t2 * uy


@njit(cache=True)
def _circle_circle(x1, y1, rho1, x2, y2, rho2):
    """Intersections of |X - c1| = rho1 and |X - c2| = rho2: on the line of centres at
    a = (rho1^2 - rho2^2 + D^2) / (2 D) from c1, +- sqrt(rho1^2 - a^2) across it."""
    dx, dy = x2 - x1, y2 - y1
    dist = math.hypot(dx, dy)
    if dist <= 0.0:
        return 0, 0.0, 0.0, 0.0, 0.0
    a = (rho1 * rho1 - rho2 * rho2 + dist * dist) / (2.0 * dist)
    h2 = rho1 * rho1 - a * a
    if h2 < 0.0:
        return 0, 0.0, 0.0, 0.0, 0.0
    h = math.sqrt(h2)
    mx, my = x1 + a * dx / dist, y1 + a * dy / dist
    return 2, mx - h * dy / dist, my + h * dx / dist, mx + h * dy / dist, my - h * dx / dist


@njit(cache=True)
def _foot(row, side, r, qx, qy):
    """Where the circle (Q, r) on ``side`` of the move touches its line or circle."""
    if row[0] == LINE:                                   # Q - s r n
        return qx + side * r * row[4], qy - side * r * row[3]
    dx, dy = qx - row[5], qy - row[6]
    dist = math.hypot(dx, dy)
    if dist <= 0.0:
        return math.nan, math.nan
    return row[5] + row[7] * dx / dist, row[6] + row[7] * dy / dist


@njit(cache=True)
def _trim(row, fx, fy, incoming):
    """Length of the move between the foot (fx, fy) and the corner: back from its end
    (``incoming``) or on from its start; and the tangent's turn over that length."""
    if row[0] == LINE:
        if incoming:
            ex, ey = row[1] + row[10] * row[3], row[2] + row[10] * row[4]
            return (ex - fx) * row[3] + (ey - fy) * row[4], 0.0
        return (fx - row[1]) * row[3] + (fy - row[2]) * row[4], 0.0
    radius, turn = row[7], row[9]
    corner_angle = row[8] + (turn * row[10] / radius if incoming else 0.0)
    angle = math.atan2(fy - row[6], fx - row[5])
    sweep = (turn * (corner_angle - angle) if incoming else turn * (angle - corner_angle))
    sweep = sweep % (2.0 * math.pi)
    return radius * sweep, turn * sweep


@njit(cache=True)
def _tangent_gap(row, trim, incoming, side, phi):
    """|tangent of the move at ``trim`` from its corner end - tangent of the blend (turning
    ``side``) at its angle ``phi``|."""
    bx, by = -side * math.sin(phi), side * math.cos(phi)
    if row[0] == LINE:
        return math.hypot(row[3] - bx, row[4] - by)
    radius, turn = row[7], row[9]
    if incoming:
        angle = row[8] + turn * (row[10] - trim) / radius
    else:
        angle = row[8] + turn * trim / radius
    return math.hypot(-turn * math.sin(angle) - bx, turn * math.cos(angle) - by)


@njit(cache=True)
def _offset(row, side, r):
    """The move's offset by r to ``side``: (is_line, x, y, ux, uy, rho): a line through
    (x, y) along u, or the circle about (x, y) of radius rho = R - s turn r."""
    if row[0] == LINE:
        return True, row[1] - side * r * row[4], row[2] + side * r * row[3], row[3], row[4], 0.0
    return False, row[5], row[6], 0.0, 0.0, row[7] - side * row[9] * r


@njit(cache=True)
def _blend_at_radius(a, b, theta, r, deviation, samples):
    """The blend of radius r between moves a and b (corner turn theta), if it is valid:
    returns (ok, trim of a, trim of b, Q_x, Q_y, start angle on the blend, sweep).
    Valid: both feet within the half of their move next to the corner (trim in (0, L/2]),
    both at distance r from Q, the blend's turn s sweep equal to the tangent's turn along
    the path it replaces (turn over a's trim + theta + turn over b's trim: no loop, no wrong
    side), its tangents at its ends those of the trimmed moves (to ``TANGENT_GAP``: rounding
    on radii tiny next to the coordinates), and its distance to a and b at most
    ``deviation`` (``_blend_deviation``)."""
    side = 1.0 if theta > 0.0 else -1.0
    a_line, ax, ay, aux, auy, arho = _offset(a, side, r)
    b_line, bx, by, bux, buy, brho = _offset(b, side, r)
    if (not a_line and arho <= 0.0) or (not b_line and brho <= 0.0):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if a_line and b_line:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0      # line-line: blend_corners' formula
    if a_line:
        count, x1, y1, x2, y2 = _line_circle(ax, ay, aux, auy, bx, by, brho)
    elif b_line:
        count, x1, y1, x2, y2 = _line_circle(bx, by, bux, buy, ax, ay, arho)
    else:
        count, x1, y1, x2, y2 = _circle_circle(ax, ay, arho, bx, by, brho)
    best = (False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    best_trim = math.inf
    for k in range(count):
        qx, qy = (x1, y1) if k == 0 else (x2, y2)
        fax, fay = _foot(a, side, r, qx, qy)
        fbx, fby = _foot(b, side, r, qx, qy)
        trim_a, turn_a = _trim(a, fax, fay, True)
        trim_b, turn_b = _trim(b, fbx, fby, False)
        if not (0.0 < trim_a <= 0.5 * a[10] and 0.0 < trim_b <= 0.5 * b[10]):
            continue
        slack = 1e-12 + 1e-12 * r
        if (abs(math.hypot(fax - qx, fay - qy) - r) > slack
                or abs(math.hypot(fbx - qx, fby - qy) - r) > slack):
            continue
        phi_start = math.atan2(fay - qy, fax - qx)
        sweep = (side * (math.atan2(fby - qy, fbx - qx) - phi_start)) % (2.0 * math.pi)
        if abs(side * sweep - (turn_a + theta + turn_b)) > 1e-6:     # not a loop
            continue
        if (_tangent_gap(a, trim_a, True, side, phi_start) > TANGENT_GAP
                or _tangent_gap(b, trim_b, False, side, phi_start + side * sweep)
                > TANGENT_GAP):
            continue
        if trim_a + trim_b < best_trim:
            best_trim = trim_a + trim_b
            best = (True, trim_a, trim_b, qx, qy, phi_start, sweep)
    ok, trim_a, trim_b, qx, qy, phi_start, sweep = best
    if ok and _blend_deviation(a, b, qx, qy, r, phi_start, side * sweep, samples,
                               deviation) > deviation:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return best


@njit(cache=True)
def _blend_deviation(a, b, qx, qy, r, phi_start, signed_sweep, samples, limit):
    """An upper bound of the blend's largest distance to the moves a and b: at M =
    ``samples`` points X_k of the blend, f_k = min(dist(X_k, a), dist(X_k, b)); f is
    1-Lipschitz and a point of the blend between X_k and X_k+1 lies within arc lengths
    e and h - e of them (h = r |sweep| / (M - 1)), so f <= (f_k + f_k+1 + h) / 2 there.
    Returns early once the bound exceeds ``limit``."""
    h = r * abs(signed_sweep) / (samples - 1)
    worst, previous = 0.0, 0.0
    for k in range(samples):
        phi = phi_start + signed_sweep * k / (samples - 1)
        x, y = qx + r * math.cos(phi), qy + r * math.sin(phi)
        f = min(_row_distance(a, x, y), _row_distance(b, x, y))
        if k > 0:
            worst = max(worst, 0.5 * (f + previous + h))
            if worst > limit:
                return worst
        previous = f
    return worst


@njit(cache=True)
def arc_corner_blends(table, corners, theta, deviation, samples, bisections):
    """The blends of the corners ``corners`` (index j: between moves j and j+1, at least
    one an arc; turn theta[j]): per corner (ok, trim of j, trim of j+1, Q_x, Q_y, r, start
    angle, sweep). r: the largest valid radius (``_blend_at_radius``): the first valid of
    r_hi, r_hi / 10, ..., r_hi / 10^SCAN_DECADES, then ``bisections`` bisections of log r
    between it and the invalid one above; r_hi = 4 min(R_line, d_half / tan(theta/2)), R_line
    the line-line radius of ``deviation``, d_half half the shorter move, and below the radius
    of an arc the blend lies inside. ok False (an exact stop) when none is valid."""
    out = np.zeros((corners.size, 8))
    for i in range(corners.size):
        j = corners[i]
        a, b, turn = table[j], table[j + 1], theta[j]
        half = 0.5 * abs(turn)
        side = 1.0 if turn > 0.0 else -1.0
        r_line = deviation / (2.0 * math.sin(0.5 * half) ** 2)
        r_high = 4.0 * min(r_line, 0.5 * min(a[10], b[10]) / math.tan(half))
        for row in (a, b):
            if row[0] == ARC and side * row[9] > 0.0:    # the blend inside this arc
                r_high = min(r_high, row[7])
        found = _blend_at_radius(a, b, turn, r_high, deviation, samples)
        radius, upper = r_high, r_high
        decade = 0
        while not found[0] and decade < SCAN_DECADES:
            upper, radius = radius, 0.1 * radius
            found = _blend_at_radius(a, b, turn, radius, deviation, samples)
            decade += 1
        if not found[0]:
            continue
        if radius < r_high:
            low = radius
            for _ in range(bisections):
                middle = math.sqrt(low * upper)
                trial = _blend_at_radius(a, b, turn, middle, deviation, samples)
                if trial[0]:
                    found, radius, low = trial, middle, middle
                else:
                    upper = middle
        ok, trim_a, trim_b, qx, qy, phi_start, sweep = found
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = 1.0, trim_a, trim_b, qx
        out[i, 4], out[i, 5], out[i, 6], out[i, 7] = qy, radius, phi_start, sweep
    return out


def blend_corners(path: ProgrammedPath, deviation: float) -> Segments:
    """The programmed moves with a circular blend at every corner it can round (step 1).

    Line-line: a corner of turning angle theta gets the arc of radius
    R = deviation / (1 - cos(theta/2)) tangent to both lines at d = R tan(theta/2) from the
    corner (its midpoint is ``deviation`` from both lines), d at most half of either line
    (R = d / tan(theta/2) then). A corner next to an arc gets the circle tangent to both
    moves (``arc_corner_blends``) of the largest radius whose distance to them is at most
    ``deviation`` and whose feet lie in the halves of the moves next to the corner; a
    trimmed arc stays an arc. Corners with no such blend, and reversals
    (theta > REVERSAL_ANGLE), are exact stops."""
    moves = _move_table(path)
    count = moves.shape[0]
    t_end, t_start = _tangents(moves[:-1], True), _tangents(moves[1:], False)
    theta = np.arctan2(t_end[:, 0] * t_start[:, 1] - t_end[:, 1] * t_start[:, 0],
                       np.sum(t_end * t_start, axis=1))
    corner = np.abs(theta) > TANGENT_ANGLE
    turnable = corner & (np.abs(theta) <= REVERSAL_ANGLE)
    lines = (moves[:-1, 0] == LINE) & (moves[1:, 0] == LINE)
    line_corners = np.flatnonzero(turnable & lines)
    arc_corners = np.flatnonzero(turnable & ~lines)

    # line-line corners: the closed form
    half = 0.5 * np.abs(theta[line_corners])
    radius = deviation / (2.0 * np.sin(0.5 * half) ** 2)       # 1 - cos h = 2 sin^2(h/2)
    reach = np.minimum.reduce([radius * np.tan(half), 0.5 * moves[line_corners, 10],
                               0.5 * moves[line_corners + 1, 10]])
    radius = reach / np.tan(half)
    unit = moves[line_corners, 3:5]
    corner_point = moves[line_corners, 1:3] + moves[line_corners, 10:11] * unit
    arc_start = corner_point - reach[:, None] * unit
    turn = np.sign(theta[line_corners])
    centre = arc_start + (radius * turn)[:, None] * np.column_stack((-unit[:, 1], unit[:, 0]))
    line_blends = np.column_stack((
        reach, reach, centre, radius,
        np.arctan2(arc_start[:, 1] - centre[:, 1], arc_start[:, 0] - centre[:, 0]),
        np.abs(theta[line_corners])))

    # corners next to an arc: the tangent circle of the largest radius that fits
    found = arc_corner_blends(moves, arc_corners, theta, deviation, BLEND_SAMPLES, BISECTIONS)
    ok = found[:, 0] > 0.5
    where = np.concatenate((line_corners, arc_corners[ok]))
    blends = np.concatenate((line_blends, found[ok, 1:]))
    order = np.argsort(where, kind="stable")
    where, blends = where[order], blends[order]
    moves[:-1, 12] = corner
    moves[where, 12] = 0.0                           # exact stops after the others

    # trim the moves: the start moves forward (a line along u, an arc by its angle), the
    # length shrinks
    cut_end, cut_start = np.zeros(count), np.zeros(count)
    cut_end[where], cut_start[where + 1] = blends[:, 0], blends[:, 1]
    line = moves[:, 0] == LINE
    moves[line, 1:3] += cut_start[line, None] * moves[line, 3:5]
    arc = ~line
    moves[arc, 8] += moves[arc, 9] * cut_start[arc] / moves[arc, 7]
    moves[arc, 1] = moves[arc, 5] + moves[arc, 7] * np.cos(moves[arc, 8])
    moves[arc, 2] = moves[arc, 6] + moves[arc, 7] * np.sin(moves[arc, 8])
    moves[:, 10] = np.maximum(moves[:, 10] - cut_start - cut_end, 0.0)

    # the blend arcs, turning towards the inside of the corner
    centre, radius, phi_start, sweep = blends[:, 2:4], blends[:, 4], blends[:, 5], blends[:, 6]
    arcs = np.zeros((where.size, moves.shape[1]))
    arcs[:, 0] = ARC
    arcs[:, 1] = centre[:, 0] + radius * np.cos(phi_start)
    arcs[:, 2] = centre[:, 1] + radius * np.sin(phi_start)
    arcs[:, 5:7] = centre
    arcs[:, 7] = radius
    arcs[:, 8] = phi_start
    arcs[:, 9] = np.sign(theta[where])
    arcs[:, 10] = radius * sweep
    arcs[:, 11] = np.minimum(moves[where, 11], moves[where + 1, 11])
    arcs[:, 13] = -1

    # interleave: move j, then its blend
    slots = np.zeros((2 * count, moves.shape[1]))
    keep = np.zeros(2 * count, dtype=bool)
    slots[0::2], keep[0::2] = moves, moves[:, 10] > 0.0
    slots[2 * where + 1], keep[2 * where + 1] = arcs, True
    table = slots[keep]
    table[-1, 12] = 1.0                            # the path ends at rest
    return Segments(table)


def segment_geometry(seg: Segments, index: np.ndarray, sigma: np.ndarray):
    """Point, unit tangent and curvature vector kappa n of segments ``index`` at local arc
    lengths ``sigma`` (arrays (n, 2))."""
    kind = seg.kind[index]
    line = kind == LINE
    point, tangent, curvature = (np.empty((index.size, 2)) for _ in range(3))
    i = index[line]
    unit = np.column_stack((seg.ux[i], seg.uy[i]))
    point[line] = np.column_stack((seg.x0[i], seg.y0[i])) + sigma[line, None] * unit
    tangent[line] = unit
    curvature[line] = 0.0
    i = index[~line]
    radius, turn = seg.radius[i], seg.turn[i]
    phi = seg.phi0[i] + turn * sigma[~line] / radius
    radial = np.column_stack((np.cos(phi), np.sin(phi)))
    point[~line] = np.column_stack((seg.cx[i], seg.cy[i])) + radius[:, None] * radial
    tangent[~line] = turn[:, None] * np.column_stack((-radial[:, 1], radial[:, 0]))
    curvature[~line] = -radial / radius[:, None]
    return point, tangent, curvature


# ---------------------------------------------------------------- compiled passes

@njit(cache=True)
def dilated_feed(s, node_segment, s_start, length, feed, radius):
    """Per grid point, the lowest feed of the segments within ``radius`` of it along the path
    (the moving average mixes the speeds of one window's travel)."""
    out = np.empty(s.size)
    n = s_start.size
    for k in range(s.size):
        j = node_segment[k]
        f = feed[j]
        m = j - 1
        while m >= 0 and s_start[m] + length[m] > s[k] - radius:
            f = min(f, feed[m])
            m -= 1
        m = j + 1
        while m < n and s_start[m] < s[k] + radius:
            f = min(f, feed[m])
            m += 1
        out[k] = f
    return out


@njit(cache=True)
def reachable_speeds(ds, x_max, tx, ty, kx, ky, ax, ay):
    """TOPP-RA on the grid (step 2): x_k = s'^2 at the grid points and u_k = s'' on each
    interval, for |t_i u + kappa n_i x| <= A_i and x <= x_max at every point, from rest to rest.

    ``ds`` (N-1,) interval lengths (0 at the joins of segments: both sides' constraints hold
    at the join); ``tx, ty`` tangent, ``kx, ky`` curvature vector at the points. Returns
    (x (N,), u (N-1,), controllable upper bound K (N,))."""
    n = x_max.size
    big = 1e300
    K = np.empty(n)
    K[n - 1] = 0.0
    for k in range(n - 2, -1, -1):
        X = K[k + 1]
        two = 2.0 * ds[k]
        bound = x_max[k]
        for axis in range(2):
            c = tx[k] if axis == 0 else ty[k]
            d = kx[k] if axis == 0 else ky[k]
            A = ax if axis == 0 else ay
            if abs(c) < 1e-12:
                continue
            # u in [(-A - sgn(c) d x)/|c|, (A - sgn(c) d x)/|c|]
            slope = -math.copysign(1.0, c) * d / abs(c)
            coef = 1.0 + two * slope
            if coef > 0.0:                               # x + 2 ds u_min(x) <= X
                bound = min(bound, (X + two * A / abs(c)) / coef)
            elif coef < 0.0:                             # x + 2 ds u_max(x) >= 0
                bound = min(bound, two * A / abs(c) / -coef)
        K[k] = max(bound, 0.0)
    x = np.empty(n)
    u = np.zeros(max(n - 1, 0))
    x[0] = 0.0
    for k in range(n - 1):
        u_low, u_high = -big, big
        for axis in range(2):
            c = tx[k] if axis == 0 else ty[k]
            d = kx[k] if axis == 0 else ky[k]
            A = ax if axis == 0 else ay
            if abs(c) < 1e-12:
                continue
            centre = -d * x[k] / c
            half = A / abs(c)
            u_low = max(u_low, centre - half)
            u_high = min(u_high, centre + half)
        if ds[k] > 0.0:
            step = min(u_high, (K[k + 1] - x[k]) / (2.0 * ds[k]))
            u[k] = max(step, u_low)
            x[k + 1] = min(max(x[k] + 2.0 * ds[k] * u[k], 0.0), K[k + 1])
        else:
            u[k] = min(max(0.0, u_low), u_high)
            x[k + 1] = min(x[k], K[k + 1])
    return x, u, K


@njit(cache=True)
def sample_time_law(s, ds, x, u, dwell, sample_time):
    """Steps 2 -> 3: the time of each interval, 2 ds / (s'_k + s'_{k+1}) (``dwell`` [s] added
    on the zero-length intervals of exact stops, where ``dwell`` > 0), and s, s', s'' and the
    interval index at t = j Ts, j = 0..ceil(T / Ts); at and after T the end at rest."""
    n = s.size
    times = np.zeros(n)
    for k in range(n - 1):
        speed_sum = math.sqrt(x[k]) + math.sqrt(x[k + 1])
        dt = 2.0 * ds[k] / speed_sum if ds[k] > 0.0 else 0.0
        times[k + 1] = times[k] + dt + dwell[k]
    total = times[n - 1]
    count = int(math.ceil(total / sample_time - 1e-9)) + 1
    sigma = np.empty(count)
    speed = np.empty(count)
    accel = np.empty(count)
    interval = np.empty(count, dtype=np.int64)
    k = 0
    for j in range(count):
        t = j * sample_time
        if t >= total:
            sigma[j], speed[j], accel[j], interval[j] = s[n - 1], 0.0, 0.0, n - 2
            continue
        while k < n - 2 and times[k + 1] <= t:
            k += 1
        tau = t - times[k]
        v0 = math.sqrt(x[k])
        if dwell[k] > 0.0:                         # at rest on the stop, then leave from rest
            tau = max(tau - dwell[k], 0.0)
        sigma[j] = min(s[k] + v0 * tau + 0.5 * u[k] * tau * tau, s[k] + ds[k])
        speed[j] = max(v0 + u[k] * tau, 0.0)
        accel[j] = u[k]
        if speed[j] == 0.0 and dwell[k] > 0.0:
            accel[j] = 0.0
        interval[j] = k
    return sigma, speed, accel, interval


@njit(cache=True)
def moving_average(raw, length):
    """Step 4: the mean of the last ``length`` rows of ``raw`` at each row, rows before the
    first taken as the first. A running sum, S[m] = S[m-1] + r[m] - r[m-length], recomputed
    directly every ``length`` rows (so its rounding does not accumulate): O(rows). Where
    the window is constant (the rests) the row itself, exactly."""
    rows, cols = raw.shape
    out = np.empty((rows, cols))
    total = np.empty(cols)
    same = 0                                       # rows up to m equal to row m
    for m in range(rows):
        equal = m > 0
        for c in range(cols):
            equal = equal and raw[m, c] == raw[m - 1, c]
        same = same + 1 if equal else 1
        if m % length == 0:                        # the direct sum
            for c in range(cols):
                acc = 0.0
                for j in range(m - length + 1, m + 1):
                    acc += raw[max(j, 0), c]
                total[c] = acc
        else:
            for c in range(cols):
                total[c] += raw[m, c] - raw[max(m - length, 0), c]
        if same >= length or same == m + 1:        # a constant window
            out[m] = raw[m]
        else:
            for c in range(cols):
                out[m, c] = total[c] / length
    return out


def moving_average_direct(raw, length):
    """``moving_average`` by the direct sum of each window (O(rows length)), for tests."""
    padded = np.concatenate((np.repeat(raw[:1], length - 1, axis=0), raw))
    return np.array([padded[m:m + length].mean(axis=0) for m in range(raw.shape[0])])


# ---------------------------------------------------------------- the planner

def filter_samples(limits: FeedLimits, sample_time: float) -> int:
    """N = ceil(max_i 2 A_i / (J_i Ts)): the moving average's length in samples (>= 1)."""
    ratio = max(2.0 * a / (j * sample_time) for a, j in zip(limits.acceleration, limits.jerk))
    return max(1, int(math.ceil(ratio - 1e-9)))


def top_path_speed(segments: Segments, limits: FeedLimits) -> float:
    """The largest path speed anywhere: min(feed, |V|) over the segments."""
    axis_speed = math.hypot(*limits.velocity)
    return float(min(np.max(segments.feed), axis_speed))


def make_grid(segments: Segments, limits: FeedLimits):
    """Arc-length grid points of every segment (both ends of each: a join appears twice,
    with a zero-length interval between): returns (segment index, local sigma, global s)."""
    top = top_path_speed(segments, limits)
    ramp = top * top / (2.0 * min(limits.acceleration))
    step = ramp / NODES_PER_RAMP
    total = float(segments.length.sum())
    step = max(step, total / MAX_NODES)
    sweep = np.where(segments.kind == ARC, segments.length / np.maximum(segments.radius, 1e-300),
                     0.0)
    intervals = np.maximum.reduce([np.full(len(segments), 2), np.ceil(segments.length / step),
                                   np.ceil(sweep / MAX_ANGLE_STEP)]).astype(np.int64)
    counts = intervals + 1
    index = np.repeat(np.arange(len(segments)), counts)
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    local_step = np.arange(counts.sum()) - np.repeat(first, counts)
    sigma = segments.length[index] * local_step / intervals[index]
    return index, sigma, segments.s_start[index] + sigma


def plan_feed(path: ProgrammedPath, limits: FeedLimits, sample_time: float = 0.001) -> Toolpath:
    """The planned toolpath of ``path`` under ``limits`` at ``sample_time`` (module docstring)."""
    if not (math.isfinite(sample_time) and sample_time > 0.0):
        raise ToolpathError(f"sample_time must be positive, got {sample_time!r}", path.name)
    window = filter_samples(limits, sample_time)
    filtered = window > 1
    blend_share = BLEND_SHARE if filtered else BLEND_SHARE + FILTER_SHARE
    segments = blend_corners(path, blend_share * limits.corner_tolerance)

    # the grid and its geometry
    node_segment, sigma, s = make_grid(segments, limits)
    _, tangent, curvature = segment_geometry(segments, node_segment, sigma)
    kappa = np.hypot(curvature[:, 0], curvature[:, 1])

    # velocity limits x_max (step 2), the feed dilated by one window's travel (step 4)
    v_lim = PLANNING_MARGIN * np.asarray(limits.velocity)
    a_lim = PLANNING_MARGIN * np.asarray(limits.acceleration)
    filter_time = window * sample_time
    travel = top_path_speed(segments, limits) * filter_time if filtered else 0.0
    feed = dilated_feed(s, node_segment, segments.s_start, segments.length, segments.feed,
                        travel)
    with np.errstate(divide="ignore"):
        x_max = np.minimum.reduce([
            feed ** 2,
            (v_lim[0] / np.abs(tangent[:, 0])) ** 2,
            (v_lim[1] / np.abs(tangent[:, 1])) ** 2,
            # exists u with |t_i u + kappa n_i x| <= A_i for both axes
            (a_lim[0] * np.abs(tangent[:, 1]) + a_lim[1] * np.abs(tangent[:, 0])) / kappa,
        ])
        if filtered:
            normal_limit = 24.0 * FILTER_SHARE * limits.corner_tolerance / filter_time ** 2
            x_max = np.minimum(x_max, normal_limit / kappa)
    # exact stops: both grid points of the stop's join, and the last point
    last_of_segment = np.cumsum(np.bincount(node_segment, minlength=len(segments))) - 1
    stops = last_of_segment[segments.stop_after]
    x_max[stops] = 0.0
    x_max[np.minimum(stops + 1, s.size - 1)] = 0.0
    x_max[0] = 0.0

    ds = np.diff(s)
    ds[last_of_segment[:-1]] = 0.0                 # joins (the two points coincide)
    x, u, _ = reachable_speeds(ds, x_max, tangent[:, 0], tangent[:, 1], curvature[:, 0],
                               curvature[:, 1], a_lim[0], a_lim[1])

    # step 3: time, then the reference at the samples
    dwell = np.zeros(ds.size)
    inner_stops = stops[stops < s.size - 1]
    dwell[inner_stops] = (window + 1) * sample_time if filtered else sample_time
    path_s, speed, accel, interval = sample_time_law(s, ds, x, u, dwell, sample_time)
    segment = node_segment[interval]
    local = np.clip(path_s - segments.s_start[segment], 0.0, segments.length[segment])
    point, tangent_k, curvature_k = segment_geometry(segments, segment, local)
    raw = np.empty((path_s.size + 1 + (window - 1), 6))
    raw[0] = (*path.start, 0.0, 0.0, 0.0, 0.0)     # at rest before the start
    body = slice(1, 1 + path_s.size)
    raw[body, 0:2] = point
    raw[body, 2:4] = tangent_k * speed[:, None]
    raw[body, 4:6] = tangent_k * accel[:, None] + curvature_k * (speed ** 2)[:, None]
    raw[1 + path_s.size - 1:] = (*path.end, 0.0, 0.0, 0.0, 0.0)   # at rest on the end
    table = moving_average(raw, window) if filtered else raw[1:]
    table[0] = (*path.start, 0.0, 0.0, 0.0, 0.0)
    table[-1] = (*path.end, 0.0, 0.0, 0.0, 0.0)
    chords = np.hypot(np.diff(table[:, 0]), np.diff(table[:, 1]))
    arc_length = np.concatenate(([0.0], np.cumsum(chords)))
    return Toolpath(path.name, path, float(sample_time), table, arc_length)


# ---------------------------------------------------------------- checks

@njit(cache=True)
def _windowed_distance(points, kind, x0, y0, x1, y1, cx, cy, radius, phi0, sweep, turn,
                       s_start, s_end):
    n = points.shape[0]
    m = kind.size
    out = np.empty(n)
    current = 0
    previous_x, previous_y = points[0, 0], points[0, 1]
    last = 0.0
    for k in range(n):
        px, py = points[k, 0], points[k, 1]
        step = math.hypot(px - previous_x, py - previous_y)
        previous_x, previous_y = px, py
        reach = 2.0 * (step + last) + 1e-9
        best, best_move = 1e300, current
        j = max(current - 1, 0)
        while j < m:
            if j > current + 2 and s_start[j] - s_end[current] > reach:
                break
            if kind[j] == LINE:
                dx, dy = x1[j] - x0[j], y1[j] - y0[j]
                ll = dx * dx + dy * dy
                along = 0.0
                if ll > 0.0:
                    along = min(max(((px - x0[j]) * dx + (py - y0[j]) * dy) / ll, 0.0), 1.0)
                d = math.hypot(px - x0[j] - along * dx, py - y0[j] - along * dy)
            else:
                rx, ry = px - cx[j], py - cy[j]
                rho = math.hypot(rx, ry)
                ang = (turn[j] * (math.atan2(ry, rx) - phi0[j])) % (2.0 * math.pi)
                if ang <= sweep[j] or sweep[j] >= 2.0 * math.pi - 1e-12:
                    d = abs(rho - radius[j])
                else:
                    e0 = math.hypot(px - (cx[j] + radius[j] * math.cos(phi0[j])),
                                    py - (cy[j] + radius[j] * math.sin(phi0[j])))
                    phi1 = phi0[j] + turn[j] * sweep[j]
                    e1 = math.hypot(px - (cx[j] + radius[j] * math.cos(phi1)),
                                    py - (cy[j] + radius[j] * math.sin(phi1)))
                    d = min(e0, e1)
            if d < best:
                best, best_move = d, j
            j += 1
        out[k] = best
        last = best
        current = best_move
    return out


def reference_deviations(toolpath: Toolpath) -> np.ndarray:
    """Per sample, the distance of the reference to the programmed moves around its place
    along the path (a sweep that follows the nearest move forward): the exact distance to
    the path wherever the path does not pass closer again elsewhere, an upper bound of it
    always. Linear in the samples (``ProgrammedPath.distance`` is samples x moves)."""
    moves = toolpath.path.moves
    kind = np.array([LINE if isinstance(m.primitive, Line) else ARC for m in moves])
    columns = np.zeros((13, len(moves)))
    lengths = np.array([m.primitive.length for m in moves])
    for j, move in enumerate(moves):
        p = move.primitive
        if isinstance(p, Line):
            columns[0:4, j] = (*p.start, *p.end)
        else:
            columns[4:10, j] = (*p.centre, p.radius, p.phi_start, p.sweep, p.direction)
    s_end = np.cumsum(lengths)
    return _windowed_distance(np.ascontiguousarray(toolpath.table[:, 0:2]), kind,
                              *columns[0:10], s_end - lengths, s_end)


def reference_deviation(toolpath: Toolpath) -> float:
    """Max distance of the planned reference to the programmed path [m]
    (``reference_deviations``)."""
    return float(np.max(reference_deviations(toolpath)))


__all__ = ["plan_feed", "reference_deviation", "reference_deviations", "blend_corners",
           "reachable_speeds", "filter_samples", "BLEND_SHARE", "FILTER_SHARE"]
