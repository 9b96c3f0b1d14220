"""Presets: both files load, the reference preset follows design.md §5, bad files fail clearly."""
import math
import re
import textwrap

import pytest

from xy_stage_analysis.presets import NODE_SCHEMAS, PresetError, load_preset

V_DESIGN = 0.020   # m/s (design.md §5.4)


@pytest.mark.parametrize("name", ["paper", "reference"])
def test_presets_load_and_build_core_objects(name):
    preset = load_preset(name)
    assert preset.sample_time == 0.001 and preset.substeps == 10
    for axis in "xy":
        assert preset.plant(axis).force_constant == 0.96
        assert preset.controller(axis).k1 == 10.0
    assert preset.contour("window").name == "window"


def test_every_core_parameter_is_written_out_in_the_reference_file():
    import yaml
    from afsmc_controller.parameters import NODE_PARAMETERS
    document = yaml.safe_load(load_preset("reference").path.read_text())
    node_only = {"sample_time", "window", "lead_ticks", *NODE_PARAMETERS}
    for node in ("/x/controller", "/y/controller", "/planner"):
        assert set(document[node]["ros__parameters"]) >= set(NODE_SCHEMAS[node]) - node_only


@pytest.mark.parametrize("axis", ["x", "y"])
def test_reference_constants_are_derived_from_its_plant(axis):
    preset = load_preset("reference")
    plant, ctrl = preset.plant(axis), preset.controller(axis)
    unit = ctrl.length_unit
    assert unit == 1e-3
    d = (plant.load_force + plant.static_friction + plant.viscous * V_DESIGN) / plant.mass / unit
    assert ctrl.disturbance_bound == pytest.approx(d, rel=1e-12)
    assert ctrl.eta == 1.0
    assert ctrl.theta_g_initial == pytest.approx(plant.force_constant / plant.mass / unit, rel=1e-12)
    assert ctrl.theta_g_floor == pytest.approx(0.1 * ctrl.theta_g_initial, rel=1e-12)
    assert ctrl.position_universe == pytest.approx(math.pi / 6, rel=1e-15)
    assert ctrl.velocity_width == pytest.approx(math.pi / 24, rel=1e-15)
    assert (ctrl.bound_f, ctrl.bound_g, ctrl.bound_p) == (20.0, 20.0, 80.0)
    assert ctrl.ball_at_initial and ctrl.clip_inputs
    assert not (ctrl.psi_pm_printed or ctrl.use_error_in_equivalent or ctrl.projection_printed)
    assert plant.friction_viscous == 0.0 and not plant.current_loop


def test_reference_plant_is_the_mm_reading_of_section_4():
    preset = load_preset("reference")
    x, y = preset.plant("x"), preset.plant("y")
    assert (x.mass, x.viscous, x.stribeck_velocity, x.static_friction) == (3.0, 100.0, 0.01, 0.24)
    assert (y.mass, y.viscous, y.stribeck_velocity, y.static_friction) == (2.8, 120.0, 0.005, 0.20)


def write(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(textwrap.dedent(text))
    return path


@pytest.mark.parametrize("body,message", [
    ("/stage:\n  ros__parameters:\n    substeps: 10.0\n", "'substeps' expects a integer"),
    ("/x/controller:\n  ros__parameters:\n    k1: 10\n", "'k1' expects a double, got integer"),
    ("/x/controller:\n  ros__parameters:\n    k2: 1.0\n", "unknown parameter 'k2'"),
    ("/x/controller:\n  ros__parameters:\n    controller: pid\n",
     "must be one of sgn, sat, sat_phi, pid_ff, afsmc"),
    ("/stage:\n  ros__parameters:\n    x:\n      mass: -3.0\n", "'x.mass' must be in"),
    ("/stage:\n  ros__parameters:\n    x:\n      mass: .nan\n", "'x.mass' must be finite"),
    ("/z/controller:\n  ros__parameters:\n    k1: 1.0\n", "unknown node '/z/controller'"),
    ("/planner:\n  k1: 1.0\n", "exactly one key 'ros__parameters'"),
    ("/planner:\n  ros__parameters:\n    sample_time: 0.002\n", "sample_time differs"),
    ("/**:\n  ros__parameters:\n    gain: 1.0\n", "no node declares parameter 'gain'"),
    ("- 1\n- 2\n", "expected a mapping"),
    ("/planner: [\n", "not valid YAML"),
])
def test_bad_files_fail_with_the_file_and_the_key(tmp_path, body, message):
    path = write(tmp_path, body)
    with pytest.raises(PresetError) as info:
        load_preset(path)
    assert message in str(info.value)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("body,where,problem", [
    ("/planner: [\n", "line 2, column 1", "expected the node content"),
    ("/stage:\n  ros__parameters:\n\tx: 1\n", "line 3, column 1", "found character '\\t'"),
    ("/stage: a: b\n", "line 1, column 10", "mapping values are not allowed here"),
])
def test_malformed_yaml_is_one_line_with_line_and_column(tmp_path, body, where, problem):
    path = write(tmp_path, body)
    with pytest.raises(PresetError) as info:
        load_preset(path)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{path}: {where}: not valid YAML: ")
    assert problem in message


def test_a_file_that_is_not_text_is_a_clear_error(tmp_path):
    path = tmp_path / "binary.yaml"
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(PresetError, match="not a UTF-8 text file"):
        load_preset(path)


def test_wildcard_section_applies_to_every_node(tmp_path):
    path = write(tmp_path, "/**:\n  ros__parameters:\n    sample_time: 0.002\n")
    preset = load_preset(path)
    assert all(values["sample_time"] == 0.002 for values in preset.nodes.values())


def test_unknown_preset_lists_the_available_ones():
    with pytest.raises(PresetError, match="available presets: .*reference"):
        load_preset("nonsense")
    with pytest.raises(PresetError, match="no such parameter file"):
        load_preset("/does/not/exist.yaml")


def test_overrides_are_validated():
    preset = load_preset("reference")
    with pytest.raises(PresetError, match="controller must be one of"):
        preset.controller("x", "pid")
    with pytest.raises(PresetError, match="contour must be one of"):
        preset.contour("triangle")


# --- keys given twice, values typed as ROS types them ---------------------------------------

@pytest.mark.parametrize("body, message", [
    ("/planner:\n  ros__parameters:\n    duration: 5.0\n    ramp_time: 0.1\n    duration: 6.0\n",
     "line 5: key 'duration' is given twice (first on line 3); ROS would silently take the last"),
    ("/stage:\n  ros__parameters:\n    x:\n      mass: 3.0\n    x:\n      viscous: 1.0\n",
     "line 5: key 'x' is given twice (first on line 3)"),
    ("/stage:\n  ros__parameters:\n    x:\n      mass: 3.0\n    x.mass: 2.0\n",
     "/stage: parameter 'x.mass' is given twice (nested and dotted)"),
    ("/planner:\n  ros__parameters:\n    duration: 5.0\nplanner:\n  ros__parameters:\n"
     "    duration: 6.0\n", "node /planner is given twice ('planner')"),
    ("/x/controller:\n  ros__parameters:\n    k1:\n", "line 3: 'k1' has no value"),
    ("/x/controller:\n  ros__parameters:\n    k1: &gain 10.0\n    eta: *gain\n",
     "line 4: an alias (*name); ROS does not support aliases"),
    ("/stage: &s\n  ros__parameters:\n    x: *s\n", "line 3: an alias (*name)"),
])
def test_a_key_given_twice_or_without_a_value_is_refused(tmp_path, body, message):
    path = write(tmp_path, body)
    with pytest.raises(PresetError) as info:
        load_preset(path)
    assert str(info.value) == f"{path}: {message}" or str(info.value).startswith(
        f"{path}: {message}")


# What rcl_yaml_param_parser made of each text, seen through rclpy (Jazzy) on this machine:
# a node started with --params-file and automatically_declare_parameters_from_overrides.
ROS_READS = [
    ("1e-7", 1e-7), ("1.0e-7", 1e-7), ("1E5", 1e5), (".5", 0.5), ("-.5e3", -500.0),
    ("+.5", 0.5), ("5.e3", 5000.0), ("1.", 1.0), ("0.", 0.0), ("1e+7", 1e7), ("00.5", 0.5),
    ("08", 8.0), ("0x1p3", 8.0), ("0x.8", 0.5), ("-0.0", -0.0), ("1e308", 1e308),
    ("2.2250738585072014e-308", 2.2250738585072014e-308), ("0x1p-1070", 8e-323),
    ("0e-999", 0.0), (".inf", math.inf), ("-.Inf", -math.inf), ("inf", math.inf),
    ("INFINITY", math.inf), ("9223372036854775808", 9.223372036854775808e18),
    ("5", 5), ("+5", 5), ("-0", 0), ("00", 0), ("010", 8), ("-010", -8), ("077", 63),
    ("0x10", 16), ("0X1A", 26), ("-0x10", -16), ("-9223372036854775808", -2 ** 63),
    ("yes", True), ("On", True), ("y", True), ("TRUE", True), ("off", False), ("No", False),
    ("n", False),
    ("1_000", "1_000"), ("0o17", "0o17"), ("0b11", "0b11"), ("1e", "1e"), ("12e", "12e"),
    (".e5", ".e5"), ("-.", "-."), ("0x", "0x"), ("1:30", "1:30"), ("1,5", "1,5"),
    ("~", "~"), ("null", "null"), ("1e400", "1e400"), ("1.8e308", "1.8e308"),
    ("1e-310", "1e-310"), ("1.0e-400", "1.0e-400"), ("0x1p-1075", "0x1p-1075"),
    ("+.nan", "+.nan"),
]


@pytest.mark.parametrize("text, expected", ROS_READS)
def test_plain_scalars_are_typed_as_ros_types_them(text, expected):
    from xy_stage_analysis.presets import ros_scalar
    value = ros_scalar(text, quoted=False)
    assert type(value) is type(expected) and value == expected
    assert math.copysign(1.0, value) == math.copysign(1.0, expected) if expected == 0.0 \
        and isinstance(expected, float) else True
    assert ros_scalar(text, quoted=True) == text           # quoted: always a string


@pytest.mark.parametrize("text, expected", [
    ("1e999999999", "1e999999999"), ("1e-999999999", "1e-999999999"),
    ("0x1p-99999999", "0x1p-99999999"), ("0.0e-999999999", 0.0)])
def test_huge_exponents_are_typed_at_once(text, expected):
    """As strtod: out of range is a string, an exact zero a double; without building the
    exact value of 10**999999999 (that would take for ever)."""
    from xy_stage_analysis.presets import ros_scalar
    assert ros_scalar(text, quoted=False) == expected


@pytest.mark.parametrize("text", [".nan", "NaN", "nan(123)", "-nan"])
def test_nan_texts_are_doubles_as_in_ros(text):
    from xy_stage_analysis.presets import ros_scalar
    assert math.isnan(ros_scalar(text, quoted=False))


def test_a_double_in_scientific_notation_loads_as_ros_reads_it(tmp_path):
    path = write(tmp_path, """\
        /stage:
          ros__parameters:
            x:
              encoder_resolution: 1e-7
              mass: 3E0
        /planner:
          ros__parameters:
            ramp_time: .25
    """)
    preset = load_preset(path)
    assert preset.nodes["/stage"]["x.encoder_resolution"] == 1e-7
    assert preset.nodes["/stage"]["x.mass"] == 3.0
    assert preset.nodes["/planner"]["ramp_time"] == 0.25


@pytest.mark.parametrize("body, message", [
    ("/stage:\n  ros__parameters:\n    substeps: 1_0\n", "expects a integer, got string '1_0'"),
    ("/stage:\n  ros__parameters:\n    joint_names: [x, y]\n", "expects a string array"),
])
def test_values_ros_would_not_take_are_refused(tmp_path, body, message):
    """YAML 1.1 (PyYAML) reads 1_0 as 10 and [x, y] as two strings; ROS reads a string and
    [string, bool]: the node would refuse them, so the preset does too."""
    path = write(tmp_path, body)
    with pytest.raises(PresetError, match=re.escape(message)):
        load_preset(path)


# --- a contour must stay inside the travel -------------------------------------------------

@pytest.mark.parametrize("contour", ["star", "circle", "four_leaf", "window"])
def test_contour_bounds_are_those_of_the_sampled_path(contour):
    import numpy as np
    from xy_stage_analysis.presets import contour_bounds
    path = load_preset("reference").contour(contour)
    points = path.sample(np.linspace(0.0, path.duration, 200_001))[:, :2]
    for (low, high), column in zip(contour_bounds(path), points.T):
        assert low == pytest.approx(column.min(), abs=1e-9)
        assert high == pytest.approx(column.max(), abs=1e-9)


@pytest.mark.parametrize("change, axis, span", [
    ("    offset_x: 0.0", "x", "x = -185.000 .. -135.000 mm"),
    ("    offset_y: 0.0", "y", "y = -185.000 .. -135.000 mm")])
def test_a_contour_that_leaves_the_travel_is_refused(tmp_path, change, axis, span):
    text = load_preset("reference").path.read_text()
    path = tmp_path / "shifted.yaml"
    assert text.count(change) == 1
    path.write_text(text.replace(change, change.replace("0.0", "-0.16")))
    preset = load_preset(path)              # the file itself is valid: -0.16 is in [-1, 1]
    with pytest.raises(PresetError) as info:
        preset.contour("circle")            # radius 25 mm about -160 mm
    assert str(info.value).startswith(f"{path}: contour circle spans {span}, outside the "
                                      f"travel of axis {axis}")
    assert preset.contour("circle", within_travel=False).name == "circle"   # for analysis
    unshifted = load_preset("reference")
    assert unshifted.contour("circle").name == "circle"
