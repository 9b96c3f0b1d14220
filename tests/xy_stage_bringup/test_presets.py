"""Presets: both files load, the reference preset follows design.md §5, bad files fail clearly."""
import math
import textwrap

import pytest

from xy_stage_bringup.presets import NODE_SCHEMAS, PresetError, load_preset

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
