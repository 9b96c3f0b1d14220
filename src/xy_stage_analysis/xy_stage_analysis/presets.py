"""Presets: ROS 2 parameter files (``config/*.yaml``) read, validated and turned into core objects.

A preset is a ROS 2 parameter YAML file with one section per node (``/stage``,
``/planner``, ``/x/controller``, ``/y/controller``) and optionally ``/**`` for
parameters shared by every node that declares them. The nodes load the same file
with ``--params-file``; this module applies the same rules without ROS so the batch
engine and the CLI fail early with a message that names the file and the key:
unknown nodes and parameters, wrong types (an integer is not a double, as in ROS),
out-of-range values and unknown choices are errors, and so is a key given twice (ROS
would silently take the last). Values are typed as ROS's own parser
(``rcl_yaml_param_parser``) types them, not by YAML 1.1 rules: ``ros_scalar``.

A contour is checked when it is chosen to run (``Preset.contour``): it must stay inside
the travel of both axes (``x.travel_min`` .. ``x.travel_max`` and the same for y of
``/stage``), where the stage would fault.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import yaml

from afsmc_controller.controller import ControllerParams
from afsmc_controller.parameters import (CONTROLLER_NODE_PARAMETERS, CONTROLLER_PARAMETERS,
                                         controller_params)
from contour_planner.contours import CONTOUR_NAMES, Contour
from contour_planner.parameters import PLANNER_PARAMETERS, planner_contour, planner_toolpath
from contour_planner.paths import path_bounds
from contour_planner.toolpath import Toolpath, ToolpathError
from stage_contract.schema import check_value
from xy_stage_analysis.batch import ClosedLoop
from xy_stage_analysis.files import write_text_atomic
from xy_stage_sim.parameters import axis_plant, stage_parameter_schema
from xy_stage_sim.plant import AxisPlant

NODE_SCHEMAS = {
    "/stage": stage_parameter_schema(),
    "/planner": PLANNER_PARAMETERS,
    "/x/controller": CONTROLLER_NODE_PARAMETERS,
    "/y/controller": {**CONTROLLER_NODE_PARAMETERS,
                      "axis": dict(CONTROLLER_NODE_PARAMETERS["axis"], default="y")},
}
WILDCARD = "/**"


class PresetError(ValueError):
    """A preset that cannot be found, parsed or validated."""


def config_directories() -> list[Path]:
    """Where preset names are looked up: the repository's ``config/``, then the package share."""
    dirs = [Path(__file__).resolve().parents[3] / "config"]
    # ament_index_python is not a dependency of this package: without it (or without an
    # ament install) the repository's config/ is all there is
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory("xy_stage_analysis")) / "config")
    except Exception:  # not installed through ament: the repository is enough
        pass
    return [d for d in dirs if d.is_dir()]


def available_presets() -> list[str]:
    names = {p.stem for d in config_directories() for p in d.glob("*.yaml")}
    return sorted(names)


def find_preset(name_or_path: str | Path) -> Path:
    """A path to a YAML file, or the name of a preset in ``config/`` (``reference``)."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.parent != Path("."):
        if not candidate.is_file():
            raise PresetError(f"{candidate}: no such parameter file")
        return candidate
    for directory in config_directories():
        path = directory / f"{name_or_path}.yaml"
        if path.is_file():
            return path
    raise PresetError(f"unknown preset {str(name_or_path)!r}; "
                      f"available presets: {', '.join(available_presets()) or 'none'}")


# --- values as ROS types them ------------------------------------------------------------
# rcl_yaml_param_parser (parse.c, get_value) types a scalar that is not quoted: one of these
# words is a bool; else what C's strtol(text, 0) reads whole, without overflow, is an
# integer (so 0x1A is 26 and 010 is 8); else what strtod reads whole without a range error
# is a double (1e-7, .5, 1E5, inf, nan, 0x1p3; the YAML words .inf and .nan too); anything
# else, and every quoted scalar, is a string. An empty value is an error.
ROS_TRUE = {"Y", "y", "yes", "Yes", "YES", "true", "True", "TRUE", "on", "On", "ON"}
ROS_FALSE = {"N", "n", "no", "No", "NO", "false", "False", "FALSE", "off", "Off", "OFF"}
ROS_YAML_FLOATS = {**{w: math.nan for w in (".nan", ".NaN", ".NAN")},
                   **{s + w: (-math.inf if s == "-" else math.inf)
                      for s in ("", "+", "-") for w in (".inf", ".Inf", ".INF")}}
_C_INTEGER = re.compile(r"([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)\Z")
_C_DECIMAL = re.compile(r"[+-]?([0-9]+\.?[0-9]*|\.[0-9]+)([eE][+-]?[0-9]+)?\Z")
_C_HEX = re.compile(r"([+-]?)0[xX]([0-9a-fA-F]*)\.?([0-9a-fA-F]*)(?:[pP]([+-]?[0-9]+))?\Z")
_C_INF = re.compile(r"[+-]?inf(inity)?\Z", re.IGNORECASE)
_C_NAN = re.compile(r"[+-]?nan(\([0-9A-Za-z_]*\))?\Z", re.IGNORECASE)
INT64 = (-2 ** 63, 2 ** 63 - 1)


def _c_integer(text: str) -> int | None:
    """strtol(text, NULL, 0) when it reads the whole text without overflow, else None."""
    match = _C_INTEGER.match(text)
    if not match:
        return None
    sign, digits = match.groups()
    if digits[:2] in ("0x", "0X"):
        value = int(digits[2:], 16)
    elif digits.startswith("0"):
        value = int(digits, 8)
    else:
        value = int(digits)
    value = -value if sign == "-" else value
    return value if INT64[0] <= value <= INT64[1] else None


def _c_double(text: str) -> float | None:
    """strtod(text) when it reads the whole text without a range error (glibc: a finite
    text that rounds to infinity, or inexactly to a subnormal or zero), else None."""
    if _C_INF.match(text):
        return -math.inf if text.startswith("-") else math.inf
    if _C_NAN.match(text):
        return math.nan
    hexadecimal = _C_HEX.match(text)
    if hexadecimal and (hexadecimal.group(2) or hexadecimal.group(3)):
        sign, whole, fraction, exponent = hexadecimal.groups()
        digits = whole + fraction
        try:
            value = float.fromhex(f"{sign}0x{whole or 0}.{fraction or 0}p{exponent or 0}")
        except OverflowError:
            return None
        exact = lambda: Fraction(int(digits, 16)) * Fraction(2) ** (    # noqa: E731
            int(exponent or 0) - 4 * len(fraction))
    elif _C_DECIMAL.match(text):
        digits = re.sub(r"[eE].*|[^0-9]", "", text)
        value = float(text)
        exact = lambda: Fraction(Decimal(text))                          # noqa: E731
    else:
        return None
    if math.isinf(value):
        return None                                     # overflow: ERANGE
    if abs(value) < 2.2250738585072014e-308 and digits.strip("0"):
        # underflow: ERANGE unless exact; a zero result from a non-zero text never is
        # (and its exponent may be huge), a subnormal one has a small exponent
        if value == 0.0 or Fraction(abs(value)) != abs(exact()):
            return None
    return value


def ros_scalar(text: str, quoted: bool):
    """The value ROS 2 reads from a YAML scalar (see above): bool, int, float or str."""
    if quoted:
        return text
    if text in ROS_TRUE:
        return True
    if text in ROS_FALSE:
        return False
    integer = _c_integer(text)
    if integer is not None:
        return integer
    if text in ROS_YAML_FLOATS:
        return ROS_YAML_FLOATS[text]
    double = _c_double(text)
    return text if double is None else double


def ros_document(node: yaml.Node, source: str, seen: set | None = None, line: int = 1):
    """A composed YAML node as plain Python data, typed as ROS types it. Errors (with the
    line), as ROS has them or would need them: a key given twice in one mapping (ROS takes
    the last), a value left empty, a key that is not a name, an alias (``*name``: ROS
    refuses it, "Will not support aliasing")."""
    seen = set() if seen is None else seen
    if id(node) in seen:       # the composer hands an alias over as the anchored node again
        raise PresetError(f"{source}: line {line}: an alias (*name); ROS does not support "
                          "aliases: write the value out")
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        mapping, lines = {}, {}
        for key_node, value_node in node.value:
            line = key_node.start_mark.line + 1
            if not isinstance(key_node, yaml.ScalarNode):
                raise PresetError(f"{source}: line {line}: a key must be a name, not a "
                                  f"{'list' if isinstance(key_node, yaml.SequenceNode) else 'mapping'}")
            key = key_node.value
            if key in mapping:
                raise PresetError(f"{source}: line {line}: key {key!r} is given twice (first "
                                  f"on line {lines[key]}); ROS would silently take the last")
            lines[key] = line
            if isinstance(value_node, yaml.ScalarNode) and value_node.style is None \
                    and value_node.value == "":
                raise PresetError(f"{source}: line {line}: {key!r} has no value")
            mapping[key] = ros_document(value_node, source, seen, line)
        return mapping
    if isinstance(node, yaml.SequenceNode):
        return [ros_document(item, source, seen, item.start_mark.line + 1) for item in node.value]
    return ros_scalar(node.value, quoted=node.style in ("'", '"'))


def _flatten(mapping: dict, source: str, node: str, prefix: str = "") -> dict:
    flat = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        items = _flatten(value, source, node, name + ".") if isinstance(value, dict) \
            else {name: value}
        for flat_name, flat_value in items.items():
            if flat_name in flat:
                raise PresetError(f"{source}: {node}: parameter {flat_name!r} is given twice "
                                  "(nested and dotted); ROS would silently take the last")
            flat[flat_name] = flat_value
    return flat


def validate_node_parameters(node: str, given: dict, source: str) -> dict:
    """Defaults of ``node`` updated with ``given``, every entry checked against the schema."""
    schema = NODE_SCHEMAS[node]
    values = {name: spec["default"] for name, spec in schema.items()}
    for name, value in given.items():
        if name not in schema:
            raise PresetError(f"{source}: {node}: unknown parameter {name!r} "
                              f"(known: {', '.join(sorted(schema))})")
        problem = check_value(value, schema[name])
        if problem:
            raise PresetError(f"{source}: {node}: parameter {name!r} {problem}")
        values[name] = value
    return values


@dataclass(frozen=True)
class Preset:
    """A validated preset: the resolved parameters of every node."""

    name: str
    path: Path
    nodes: dict = field(repr=False)   # node name -> {parameter: value}
    # toolpaths it carries beside the contours of Table 1, by name (``with_toolpaths``)
    toolpaths: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def sample_time(self) -> float:
        return self.nodes["/stage"]["sample_time"]

    @property
    def substeps(self) -> int:
        return self.nodes["/stage"]["substeps"]

    def plant(self, axis: str) -> AxisPlant:
        return axis_plant(self.nodes["/stage"], axis)

    def controller(self, axis: str, law: str | None = None) -> ControllerParams:
        values = dict(self.nodes[f"/{axis}/controller"])
        if law is not None:
            problem = check_value(law, CONTROLLER_PARAMETERS["controller"])
            if problem:
                raise PresetError(f"controller {problem}")
            values["controller"] = law
        return controller_params(values)

    def closed_loop(self, law: str, plant_x: AxisPlant | None = None,
                    plant_y: AxisPlant | None = None) -> ClosedLoop:
        """The batch engine's ``ClosedLoop`` of this preset with the control law ``law`` on
        both axes; the plants default to the preset's (pass others for a what-if)."""
        return ClosedLoop(self.plant("x") if plant_x is None else plant_x,
                          self.plant("y") if plant_y is None else plant_y,
                          self.controller("x", law), self.controller("y", law),
                          self.sample_time, self.substeps)

    def contour(self, name: str | None = None, within_travel: bool = True) -> Contour | Toolpath:
        """The contour ``name`` (default: the planner's) with the preset's sizes; by
        default refused (``PresetError``) if it leaves the travel of an axis, where the
        stage would fault. ``within_travel=False`` builds it anyway (to analyse a
        recording).

        A toolpath takes the place of a contour: ``name`` may be the name of a toolpath
        the preset carries (``with_toolpaths``) or of the planner's ``toolpath`` file (its
        stem), and without ``name`` a preset whose planner sets ``toolpath`` gives that
        toolpath (``contour_planner.parameters.planner_toolpath``)."""
        planner = self.nodes["/planner"]
        file = planner.get("toolpath", "")
        if name is not None and name in self.toolpaths:
            path = self.toolpaths[name]
        elif file and (name is None or name == toolpath_name(file)):
            path = self.toolpaths.get(toolpath_name(file)) or self._load_toolpath(file)
        else:
            if name is not None:
                problem = check_value(name, PLANNER_PARAMETERS["contour"])
                if problem:
                    raise PresetError(f"contour {problem}")
            path = planner_contour(planner, name)
        if within_travel:
            problem = travel_problem(path, self.nodes["/stage"])
            if problem:
                raise PresetError(f"{self.path}: {problem}")
        return path

    def _load_toolpath(self, file: str | Path) -> Toolpath:
        try:
            return planner_toolpath(self.nodes["/planner"], file)
        except ToolpathError as exc:
            raise PresetError(f"toolpath {file}: {exc}") from exc

    def with_toolpaths(self, *files: str | Path, planner: bool = False) -> "Preset":
        """This preset carrying the toolpaths of ``files``, each read and feed-planned
        under the preset's ``/planner`` feed limits and checked against the travel
        (``PresetError`` names the file). With ``planner`` (one file), the planner's
        ``toolpath`` parameter is set to it too: what a graph run streams. A toolpath must
        not share its name (the file's stem) with a contour or another toolpath."""
        if planner and len(files) != 1:
            raise PresetError("the planner streams one toolpath")
        toolpaths = dict(self.toolpaths)
        for file in files:
            name = toolpath_name(file)
            if name in CONTOUR_NAMES or name in toolpaths:
                raise PresetError(f"toolpath {file}: its name {name!r} is taken (by "
                                  f"{'a contour' if name in CONTOUR_NAMES else 'another toolpath'}"
                                  "); the name is the file's stem: rename the file")
            toolpaths[name] = self._load_toolpath(file)
            problem = travel_problem(toolpaths[name], self.nodes["/stage"])
            if problem:
                raise PresetError(f"toolpath {file}: {problem}")
        nodes = self.nodes
        if planner:
            nodes = {node: dict(values) for node, values in self.nodes.items()}
            nodes["/planner"]["toolpath"] = str(files[0])
        return dataclasses.replace(self, nodes=nodes, toolpaths=toolpaths)

    def carrying(self, *toolpaths: Toolpath) -> "Preset":
        """This preset carrying ``toolpaths`` that are already planned (e.g. made in code),
        by their names, for ``contour(name)`` and the batch engine."""
        return dataclasses.replace(self, toolpaths={**self.toolpaths,
                                                    **{t.name: t for t in toolpaths}})


TOOLPATH_FOLDER = "toolpath"       # where a run folder keeps the copy of its toolpath file


def run_folder_toolpath(folder: str | Path, file: str) -> str:
    """The toolpath file of a run folder's planner (``file``, as its params.yaml names
    it): the folder's own copy (``<folder>/toolpath/<name>``) where the folder is now, so
    a moved or copied run folder still finds it; else ``file`` as it is ('' stays '')."""
    if not file:
        return file
    copied = Path(folder) / TOOLPATH_FOLDER / Path(file).name
    return str(copied) if copied.is_file() else file


def toolpath_name(file: str | Path) -> str:
    """The name of a toolpath file's toolpath (and of its run): the file's stem."""
    return Path(file).stem


def contour_bounds(contour) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (y_min, y_max)) of the path: line ends, arc ends and the extreme
    points of each arc (its angles at multiples of 90 degrees within its sweep), and of
    a toolpath's planned reference (``contour_planner.parameters.path_bounds``)."""
    xmin, ymin, xmax, ymax = path_bounds(contour)
    return (xmin, xmax), (ymin, ymax)


def travel_problem(contour, stage: dict) -> str | None:
    """Why ``contour`` (or a toolpath) cannot run on the stage of these /stage parameters
    (it leaves the travel of an axis), or None."""
    for axis, (low, high) in zip("xy", contour_bounds(contour)):
        t_min, t_max = stage[f"{axis}.travel_min"], stage[f"{axis}.travel_max"]
        if low < t_min or high > t_max:
            kind = "contour" if isinstance(contour, Contour) else "toolpath"
            return (f"{kind} {contour.name} spans {axis} = {low * 1e3:.3f} .. {high * 1e3:.3f} "
                    f"mm, outside the travel of axis {axis} ({axis}.travel_min "
                    f"{t_min * 1e3:g} mm .. {axis}.travel_max {t_max * 1e3:g} mm): the stage "
                    "would fault; change the "
                    + ("contour's size or offset" if kind == "contour" else "toolpath")
                    + ", or the travel")
    return None


def yaml_problem(exc: yaml.YAMLError) -> str:
    """One line for a YAML error: where (line and column, counted from 1) and what."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None)
    if mark is None or problem is None:         # an error without a position
        return "not valid YAML: " + " ".join(str(exc).split())
    context = getattr(exc, "context", None)
    return (f"line {mark.line + 1}, column {mark.column + 1}: not valid YAML: {problem}"
            + (f" ({context})" if context else ""))


def load_preset(name_or_path: str | Path) -> Preset:
    """Find, parse and validate a preset; every problem is a ``PresetError``."""
    path = find_preset(name_or_path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise PresetError(f"{source}: not a UTF-8 text file (byte {exc.start})") from exc
    except OSError as exc:
        raise PresetError(f"{source}: cannot read it ({exc.strerror})") from exc
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        raise PresetError(f"{source}: {yaml_problem(exc)}") from exc
    document = None if root is None else ros_document(root, source)
    if not isinstance(document, dict):
        raise PresetError(f"{source}: expected a mapping of node names to 'ros__parameters'")
    sections = {}
    for key, body in document.items():
        node = key if str(key).startswith("/") else f"/{key}"
        if node in sections:
            raise PresetError(f"{source}: node {node} is given twice ({key!r}); ROS would "
                              "silently merge them")
        if node != WILDCARD and node not in NODE_SCHEMAS:
            raise PresetError(f"{source}: unknown node {key!r} "
                              f"(known: {', '.join([WILDCARD, *NODE_SCHEMAS])})")
        if not isinstance(body, dict) or set(body) != {"ros__parameters"} \
                or not isinstance(body["ros__parameters"], dict):
            raise PresetError(f"{source}: {key}: expected exactly one key 'ros__parameters' "
                              "holding a mapping")
        sections[node] = _flatten(body["ros__parameters"], source, node)
    shared = sections.pop(WILDCARD, {})
    for name in shared:
        if not any(name in schema for schema in NODE_SCHEMAS.values()):
            raise PresetError(f"{source}: {WILDCARD}: no node declares parameter {name!r}")
    nodes = {}
    for node, schema in NODE_SCHEMAS.items():
        given = {k: v for k, v in shared.items() if k in schema}
        given.update(sections.get(node, {}))
        nodes[node] = validate_node_parameters(node, given, source)
    times = {node: values["sample_time"] for node, values in nodes.items()}
    if len(set(times.values())) != 1:
        raise PresetError(f"{source}: sample_time differs between nodes: {times}")
    return Preset(path.stem, path, nodes)


def write_parameter_file(path: Path, nodes: dict) -> None:
    """Write resolved node parameters ({node: {flat.name: value}}) as a ROS 2 parameter file,
    whole or not at all (``files.write_text_atomic``)."""
    document = {}
    for node, values in nodes.items():
        tree: dict = {}
        for name, value in values.items():
            *parents, leaf = name.split(".")
            branch = tree
            for parent in parents:
                branch = branch.setdefault(parent, {})
            branch[leaf] = list(value) if isinstance(value, tuple) else value
        document[node] = {"ros__parameters": tree}
    class Dumper(yaml.SafeDumper):
        pass

    # quote every string value: rcl's parser reads a bare y or n as a bool
    Dumper.add_representer(str, lambda d, v: d.represent_scalar("tag:yaml.org,2002:str", v,
                                                                 style='"'))
    write_text_atomic(path, "# resolved parameters of this run (ROS 2 parameter file)\n"
                      + yaml.dump(document, Dumper=Dumper, sort_keys=False))
