"""G-code (RS274/NGC) reader and writer for a 2-axis stage: the subset that programs lines
and circular arcs in the x-y plane. No ROS.

Read (``read_gcode`` for a file, ``parse_gcode`` for a string):

- motion: G0 (rapid), G1 (line), G2 / G3 (clockwise / counter-clockwise arc), modal: a
  block with only X / Y (or I / J / R) continues the last motion mode;
- arcs: the centre form (I, J: the centre offset from the start with G91.1, the default,
  or the absolute centre with G90.1; no X / Y: a full circle) and the radius form
  (R > 0: the arc of at most 180 deg, R < 0: the arc of more than 180 deg);
- G17 (the x-y plane; G18 / G19 are refused), G20 / G21 (inch / mm; mm until told),
  G90 / G91 (absolute / incremental X Y; absolute until told), G90.1 / G91.1 (absolute /
  incremental I J; incremental until told); G40 and G94 are accepted as what they state
  (no cutter compensation, feed per minute: the only modes there are);
- F: feed in units per minute, F [mm/min] -> F / 60000 [m/s] (G21),
  F [in/min] -> 0.0254 F / 60 [m/s] (G20), converted with the units in force when F is read;
- comments ``( ... )`` and ``; ...``, N line numbers (the first word of a block), ``%`` tape
  markers (a line of its own), M2 / M30: the program ends (lines after it are not read).

Anything else is refused, never ignored: a ``ToolpathError`` whose message starts with
``file:LINE`` and names the word (Z, S, T, M3, G41, an unknown letter, a malformed number,
a word given twice, two motion codes in one block, I / J / R without G2 / G3, a centre-form
arc whose end radius differs from its start radius by more than ``ARC_RADIUS_TOLERANCE``,
a radius-form arc whose chord is longer than 2|R| (beyond the same tolerance), a feed
move (G1 / G2 / G3) before any F).

The path starts at the first programmed point: the first G0 / G1 to an absolute X and Y
defines the start; it is not a move of the path (the planner's approach goes there). An
arc, an incremental move or a move that programs only one axis before that is refused (the
position it starts from is not known). Coordinates are in the stage frame, in metres.

An arc's centre form program is made exact: the centre is moved onto the perpendicular
bisector of the chord (at most about the radius tolerance), so the arc runs exactly from
the programmed start to the programmed end.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

from contour_planner.contours import Arc, Line
from contour_planner.programmed import Move, ProgrammedPath, ToolpathError, primitive_end

MM = 1e-3                        # [m] per mm (G21)
INCH = 0.0254                    # [m] per inch (G20)
ARC_RADIUS_TOLERANCE = 2e-6      # [m]: |r_end - r_start| of an I J arc, 2|R| - chord of an R arc
MIN_MOVE = 1e-12                 # [m]: a move shorter than this is no move (dropped)

# one word: a letter and a decimal number (RS274: sign, digits, at most one point)
_WORD = re.compile(r"([A-Za-z])\s*([+-]?(?:\d+\.?\d*|\.\d+))")

# words refused with a reason (all other letters than the supported ones are refused too)
_REFUSED_LETTERS = {
    "Z": "a 2-axis stage has no Z axis", "A": "no rotary axis A", "B": "no rotary axis B",
    "C": "no rotary axis C", "U": "no axis U", "V": "no axis V", "W": "no axis W",
    "K": "K is an arc offset outside the x-y plane", "S": "no spindle (S speed)",
    "T": "no tool changer (T tool)", "H": "no tool length offsets (H)",
    "D": "no cutter radius compensation (D)", "P": "no dwell or parameter words (P)",
    "Q": "no canned cycles (Q)", "L": "no L words", "E": "no extruder (E)", "O": "no O subroutines",
}
_REFUSED_G = {
    18.0: "only the x-y plane (G17) exists", 19.0: "only the x-y plane (G17) exists",
    41.0: "no cutter radius compensation",
    42.0: "no cutter radius compensation", 43.0: "no tool length offsets",
    4.0: "no dwell", 28.0: "no home return", 92.0: "no coordinate system offsets",
    93.0: "only feed in units per minute (G94), no inverse time",
    81.0: "no canned cycles", 80.0: "no canned cycles",
}
_MOTION = {0.0: "G0", 1.0: "G1", 2.0: "G2", 3.0: "G3"}


def read_gcode(file: str | Path, *, name: str | None = None,
               default_feed: float | None = None) -> ProgrammedPath:
    """The programmed path of the G-code file ``file``; ``name`` defaults to its stem.
    ``default_feed`` [m/s]: the feed of feed moves before the first F; ``None`` (the
    default) refuses them."""
    file = Path(file)
    try:
        text = file.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ToolpathError(f"cannot read G-code file: {error}", file.name) from error
    return parse_gcode(text, source=file.name, name=name or file.stem,
                       default_feed=default_feed)


def _words(code: str, where: str) -> list[tuple[str, float, str]]:
    """The words of one block (comments removed): (letter upper-case, value, text)."""
    words, position = [], 0
    while position < len(code):
        if code[position].isspace():
            position += 1
            continue
        match = _WORD.match(code, position)
        if match is None:
            rest = code[position:].split()[0]
            if code[position].isalpha():
                raise ToolpathError(f"word {rest!r}: malformed or missing number", where)
            raise ToolpathError(f"{rest!r} is not a word (a letter and a number)", where)
        end = match.end()
        if end < len(code) and not (code[end].isspace() or code[end].isalpha()):
            raise ToolpathError(f"word {code[position:].split()[0]!r}: malformed number", where)
        words.append((match.group(1).upper(), float(match.group(2)),
                      match.group(0).replace(" ", "").upper()))
        position = end
    return words


def _strip_comments(line: str, where: str) -> str:
    """The line without ``( ... )`` comments and without ``; ...`` to its end."""
    out, depth = [], 0
    for char in line:
        if depth == 0 and char == ";":
            break
        if char == "(":
            if depth:
                raise ToolpathError("nested '(' in a comment", where)
            depth = 1
        elif char == ")":
            if not depth:
                raise ToolpathError("')' without '('", where)
            depth = 0
        elif not depth:
            out.append(char)
    if depth:
        raise ToolpathError("comment '(' is not closed on its line", where)
    return "".join(out)


def _centre_from_radius(start, end, radius: float, clockwise: bool, where: str):
    """Centre and radius of the R-form arc from ``start`` to ``end``: on the chord's
    perpendicular bisector at h = sqrt(R^2 - (d/2)^2) from its midpoint, on the right of
    the chord for G2 with R > 0, on the left for G3 with R > 0, the other side for R < 0."""
    dx, dy = end[0] - start[0], end[1] - start[1]
    chord = math.hypot(dx, dy)
    if chord < MIN_MOVE:
        raise ToolpathError("word R: a radius-form arc needs an end point other than its "
                            "start (program a full circle with I / J)", where)
    if chord > 2.0 * abs(radius) + ARC_RADIUS_TOLERANCE:
        raise ToolpathError(f"word R: chord {chord / MM:.6g} mm is longer than 2|R| = "
                            f"{2 * abs(radius) / MM:.6g} mm", where)
    h = math.sqrt(max(radius * radius - 0.25 * chord * chord, 0.0))
    left = (-dy / chord, dx / chord)
    side = (1.0 if not clockwise else -1.0) * (1.0 if radius > 0 else -1.0)
    centre = (0.5 * (start[0] + end[0]) + side * h * left[0],
              0.5 * (start[1] + end[1]) + side * h * left[1])
    return centre, math.hypot(h, 0.5 * chord)


def _exact_centre(start, end, centre, where: str):
    """The I J centre checked (|r_end - r_start| <= ARC_RADIUS_TOLERANCE) and moved onto
    the perpendicular bisector of the chord: (centre, radius) of an arc through both ends."""
    r_start = math.hypot(start[0] - centre[0], start[1] - centre[1])
    r_end = math.hypot(end[0] - centre[0], end[1] - centre[1])
    if r_start < MIN_MOVE:
        raise ToolpathError("words I J: the arc centre is its start point (radius 0)", where)
    if abs(r_end - r_start) > ARC_RADIUS_TOLERANCE:
        raise ToolpathError(f"words I J: end radius {r_end / MM:.6g} mm differs from start "
                            f"radius {r_start / MM:.6g} mm by more than "
                            f"{ARC_RADIUS_TOLERANCE / MM:g} mm", where)
    dx, dy = end[0] - start[0], end[1] - start[1]
    chord = math.hypot(dx, dy)
    if chord < MIN_MOVE:
        return centre, r_start
    left = (-dy / chord, dx / chord)
    mid = (0.5 * (start[0] + end[0]), 0.5 * (start[1] + end[1]))
    offset = (centre[0] - mid[0]) * left[0] + (centre[1] - mid[1]) * left[1]
    centre = (mid[0] + offset * left[0], mid[1] + offset * left[1])
    return centre, math.hypot(start[0] - centre[0], start[1] - centre[1])


def _arc(start, end, centre, radius: float, clockwise: bool) -> Arc:
    """The arc about ``centre`` from ``start`` to ``end``; a full turn when they coincide."""
    phi_start = math.atan2(start[1] - centre[1], start[0] - centre[0])
    phi_end = math.atan2(end[1] - centre[1], end[0] - centre[0])
    if clockwise:
        sweep = (phi_start - phi_end) % (2.0 * math.pi)
    else:
        sweep = (phi_end - phi_start) % (2.0 * math.pi)
    if math.hypot(end[0] - start[0], end[1] - start[1]) < MIN_MOVE:
        sweep = 2.0 * math.pi
    direction = -1.0 if clockwise else 1.0
    return Arc(centre, radius, phi_start, phi_start + direction * sweep)


class _Reader:
    """The modal state of the interpreter while it reads blocks."""

    def __init__(self, source: str, default_feed: float | None):
        self.source = source
        self.unit = MM
        self.incremental = False
        self.arc_centre_absolute = False
        self.motion: str | None = None
        self.feed: float | None = default_feed
        self.position: tuple[float, float] | None = None
        self.moves: list[Move] = []
        self.ended = False

    def block(self, number: int, line: str) -> None:
        where = f"{self.source}:{number}"
        code = _strip_comments(line, where).strip()
        if not code or code == "%":
            return
        words = _words(code, where)
        seen: dict[str, str] = {}
        motion = None
        programmed: dict[str, float] = {}
        for index, (letter, value, text) in enumerate(words):
            if letter == "N":
                if index != 0:
                    raise ToolpathError(f"word {text!r}: a line number must be the first word",
                                        where)
                continue
            if letter == "G":
                motion = self._g_word(value, text, motion, seen, where)
            elif letter == "M":
                if value not in (2.0, 30.0):
                    raise ToolpathError(f"word {text!r} is not supported (only M2 / M30, "
                                        f"program end)", where)
                self.ended = True
            elif letter in "XYIJRF":
                if letter in programmed:
                    raise ToolpathError(f"word {text!r}: {letter} is given twice", where)
                programmed[letter] = value
            elif letter in _REFUSED_LETTERS:
                raise ToolpathError(f"word {text!r} refused: {_REFUSED_LETTERS[letter]}", where)
            else:
                raise ToolpathError(f"word {text!r} is not supported", where)
        if "F" in programmed:
            if not programmed["F"] > 0.0:
                raise ToolpathError(f"word F{programmed['F']:g}: feed must be positive", where)
            self.feed = programmed["F"] * self.unit / 60.0
        if motion is not None:
            self.motion = motion
        if any(k in programmed for k in "XYIJR"):
            self._move(programmed, motion is not None, where)

    def _g_word(self, value, text, motion, seen, where):
        code = round(value * 10.0) / 10.0
        if abs(code - value) > 1e-9:
            raise ToolpathError(f"word {text!r} is not a G code", where)
        groups = {0.0: "motion", 1.0: "motion", 2.0: "motion", 3.0: "motion", 17.0: "plane",
                  20.0: "units", 21.0: "units", 90.0: "distance", 91.0: "distance",
                  90.1: "arc centre", 91.1: "arc centre",
                  40.0: "compensation", 94.0: "feed mode"}
        if code in _REFUSED_G:
            raise ToolpathError(f"word {text!r} refused: {_REFUSED_G[code]}", where)
        if code not in groups:
            raise ToolpathError(f"word {text!r} is not supported", where)
        group = groups[code]
        if group in seen:
            raise ToolpathError(f"word {text!r}: two {group} codes in one block "
                                f"({seen[group]} and {text})", where)
        seen[group] = text
        if code in (20.0, 21.0):
            self.unit = INCH if code == 20.0 else MM
        elif code in (90.0, 91.0):
            self.incremental = code == 91.0
        elif code in (90.1, 91.1):
            self.arc_centre_absolute = code == 90.1
        elif group == "motion":
            return _MOTION[code]
        return motion

    def _move(self, words: dict[str, float], motion_in_block: bool, where: str) -> None:
        motion = self.motion
        label = motion or "modal motion"
        if motion is None:
            raise ToolpathError(f"words {''.join(k for k in 'XYIJR' if k in words)}: no motion "
                                f"mode (G0 / G1 / G2 / G3) programmed yet", where)
        arc_words = [k for k in "IJR" if k in words]
        if motion in ("G0", "G1") and arc_words:
            raise ToolpathError(f"word {arc_words[0]}{words[arc_words[0]]:g}: arc words need "
                                f"G2 / G3 (motion is {motion})", where)
        if motion != "G0" and self.feed is None:
            raise ToolpathError(f"word {motion}: no feed programmed (F) before this feed move",
                                where)
        unit = self.unit
        if self.position is None:
            if motion in ("G2", "G3"):
                raise ToolpathError(f"word {label}: an arc cannot be the first move (its start "
                                    f"is not known; program G0 X.. Y.. first)", where)
            if self.incremental:
                raise ToolpathError(f"word {label}: incremental (G91) move before the first "
                                    f"programmed point", where)
            if not ("X" in words and "Y" in words):
                raise ToolpathError(f"word {label}: the first move must program both X and Y",
                                    where)
            self.position = (words["X"] * unit, words["Y"] * unit)
            return
        x0, y0 = self.position
        if self.incremental:
            end = (x0 + words.get("X", 0.0) * unit, y0 + words.get("Y", 0.0) * unit)
        else:
            end = (words["X"] * unit if "X" in words else x0,
                   words["Y"] * unit if "Y" in words else y0)
        start = self.position
        if motion in ("G0", "G1"):
            if math.hypot(end[0] - x0, end[1] - y0) < MIN_MOVE:
                self.position = end
                return
            primitive = Line(start, end)
        else:
            clockwise = motion == "G2"
            if "R" in words:
                if "I" in words or "J" in words:
                    raise ToolpathError("word R: give either R or I / J, not both", where)
                centre, radius = _centre_from_radius(start, end, words["R"] * unit, clockwise,
                                                     where)
            else:
                if not ("I" in words or "J" in words):
                    raise ToolpathError(f"word {label}: an arc needs I / J or R", where)
                if self.arc_centre_absolute:
                    if not ("I" in words and "J" in words):
                        raise ToolpathError(f"word {label}: with G90.1 (absolute arc centre) "
                                            f"an arc needs both I and J", where)
                    centre = (words["I"] * unit, words["J"] * unit)
                else:
                    centre = (x0 + words.get("I", 0.0) * unit, y0 + words.get("J", 0.0) * unit)
                centre, radius = _exact_centre(start, end, centre, where)
            primitive = _arc(start, end, centre, radius, clockwise)
            end = tuple(float(v) for v in primitive_end(primitive))
            if math.hypot(end[0] - start[0], end[1] - start[1]) < MIN_MOVE:
                end = start
        self.moves.append(Move(primitive, self.feed if self.feed is not None else 0.0,
                               rapid=motion == "G0", source=where))
        self.position = end


def parse_gcode(text: str, *, source: str = "<gcode>", name: str | None = None,
                default_feed: float | None = None) -> ProgrammedPath:
    """The programmed path of the G-code ``text``; ``source`` names it in messages
    (``source:LINE``), ``name`` (default: ``source`` without its suffix) names the path."""
    reader = _Reader(source, default_feed)
    for number, line in enumerate(text.splitlines(), start=1):
        reader.block(number, line)
        if reader.ended:
            break
    if not reader.moves:
        raise ToolpathError("the program has no moves after its first point", source)
    return ProgrammedPath(name or Path(source).stem, tuple(reader.moves))


def _number(value_m: float) -> str:
    """A coordinate in mm with 12 decimals (1e-15 m), trailing zeros dropped."""
    text = f"{value_m / MM:.12f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def write_gcode(path: ProgrammedPath) -> str:
    """G-code (G21 mm, G90, G91.1 incremental I J) that ``read_gcode`` reads back as
    ``path``: a G0 to its start, then G0 / G1 / G2 / G3 moves with I J centres, F in mm/min
    when the feed changes, M2."""
    lines = ["%", f"({path.name})", "G17 G21 G90 G91.1"]
    start = path.start
    lines.append(f"G0 X{_number(start[0])} Y{_number(start[1])}")
    feed = None
    position = start
    for move in path.moves:
        primitive = move.primitive
        end = primitive_end(primitive)
        words = []
        if isinstance(primitive, Line):
            words.append("G0" if move.rapid else "G1")
        else:
            if primitive.sweep > 2.0 * math.pi + 1e-12:
                raise ToolpathError("an arc of more than one turn cannot be written",
                                    move.source or path.name)
            words.append("G2" if primitive.direction < 0 else "G3")
        words += [f"X{_number(end[0])}", f"Y{_number(end[1])}"]
        if isinstance(primitive, Arc):
            words += [f"I{_number(primitive.centre[0] - position[0])}",
                      f"J{_number(primitive.centre[1] - position[1])}"]
        if not move.rapid and move.feed != feed:
            feed = move.feed
            words.append(f"F{feed * 60.0 / MM:.9g}")
        lines.append(" ".join(words))
        position = end
    lines += ["M2", "%"]
    return "\n".join(lines) + "\n"


__all__ = ["read_gcode", "parse_gcode", "write_gcode", "ARC_RADIUS_TOLERANCE"]
