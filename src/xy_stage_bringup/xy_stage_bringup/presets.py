"""Presets: ROS 2 parameter files (``config/*.yaml``) read, validated and turned into core objects.

A preset is a ROS 2 parameter YAML file with one section per node (``/stage``,
``/planner``, ``/x/controller``, ``/y/controller``) and optionally ``/**`` for
parameters shared by every node that declares them. The nodes load the same file
with ``--params-file``; this module applies the same rules without ROS so the batch
engine and the CLI fail early with a message that names the file and the key:
unknown nodes and parameters, wrong types (an integer is not a double, as in ROS),
out-of-range values and unknown choices are errors.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from afsmc_controller.controller import ControllerParams
from afsmc_controller.parameters import (CONTROLLER_NODE_PARAMETERS, CONTROLLER_PARAMETERS,
                                         controller_params)
from contour_planner.contours import Contour
from contour_planner.parameters import PLANNER_PARAMETERS, planner_contour
from stage_contract.schema import check_value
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
    try:
        from ament_index_python.packages import get_package_share_directory
        dirs.append(Path(get_package_share_directory("xy_stage_bringup")) / "config")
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


def _flatten(mapping: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in mapping.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, name + "."))
        else:
            flat[name] = value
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

    def contour(self, name: str | None = None) -> Contour:
        if name is not None:
            problem = check_value(name, PLANNER_PARAMETERS["contour"])
            if problem:
                raise PresetError(f"contour {problem}")
        return planner_contour(self.nodes["/planner"], name)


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
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise PresetError(f"{source}: {yaml_problem(exc)}") from exc
    if not isinstance(document, dict):
        raise PresetError(f"{source}: expected a mapping of node names to 'ros__parameters'")
    sections = {}
    for key, body in document.items():
        node = key if str(key).startswith("/") else f"/{key}"
        if node != WILDCARD and node not in NODE_SCHEMAS:
            raise PresetError(f"{source}: unknown node {key!r} "
                              f"(known: {', '.join([WILDCARD, *NODE_SCHEMAS])})")
        if not isinstance(body, dict) or set(body) != {"ros__parameters"} \
                or not isinstance(body["ros__parameters"], dict):
            raise PresetError(f"{source}: {key}: expected exactly one key 'ros__parameters' "
                              "holding a mapping")
        sections[node] = _flatten(body["ros__parameters"])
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
    """Write resolved node parameters ({node: {flat.name: value}}) as a ROS 2 parameter file."""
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
    path.write_text("# resolved parameters of this run (ROS 2 parameter file)\n"
                    + yaml.dump(document, Dumper=Dumper, sort_keys=False))
