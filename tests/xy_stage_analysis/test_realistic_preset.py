"""The `realistic` preset: `tuned` measured as a real stage is (0.1 um encoders, a few nm of
seeded position noise), every law on the observer (docs/sensing.md).
Targets of the issue on the batch engine: AFSMC mean ATE <= 2 um, TV <= 500 A/s per contour."""
import dataclasses

import numpy as np
import pytest

from afsmc_controller.controller import CONTROLLER_NAMES
from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.batch import run_case
from xy_stage_analysis.presets import NODE_SCHEMAS, load_preset

ATE_TARGET_UM = 2.0
TV_TARGET_A_PER_S = 500.0
SENSING = {"encoder_resolution", "position_noise", "measurement_delay"}
OBSERVER = {"estimator", "observer_bandwidth", "observer_delay"}


@pytest.fixture(scope="module")
def realistic():
    return load_preset("realistic")


@pytest.fixture(scope="module")
def afsmc(realistic):
    return {c: run_case(realistic, c, "afsmc").metrics for c in CONTOUR_NAMES}


def with_estimator(preset, estimator):
    nodes = {node: dict(values) for node, values in preset.nodes.items()}
    for axis in "xy":
        nodes[f"/{axis}/controller"]["estimator"] = estimator
    return dataclasses.replace(preset, nodes=nodes)


def test_it_is_tuned_plus_sensing_and_the_observer(realistic):
    tuned = load_preset("tuned")
    assert realistic.nodes["/planner"] == tuned.nodes["/planner"]
    assert realistic.sample_time == tuned.sample_time and realistic.substeps == tuned.substeps
    stage = {k for k in NODE_SCHEMAS["/stage"]
             if realistic.nodes["/stage"][k] != tuned.nodes["/stage"][k]}
    assert stage == {"noise_seed"} | {f"{a}.{n}" for a in "xy" for n in SENSING - {"measurement_delay"}}
    for axis in "xy":
        plant = realistic.plant(axis)
        assert plant.encoder_resolution == 1e-7
        assert 1e-9 <= plant.position_noise <= 1e-8           # a few nm RMS
        controller = {k for k, v in realistic.nodes[f"/{axis}/controller"].items()
                      if v != tuned.nodes[f"/{axis}/controller"][k]}
        assert controller == {"estimator"}                   # the rest is tuned's, as is
        assert realistic.nodes[f"/{axis}/controller"]["estimator"] == "observer"


@pytest.mark.parametrize("axis", ["x", "y"])
def test_observer_follows_its_design_rule(realistic, axis):
    c, plant = realistic.controller(axis), realistic.plant(axis)
    assert c.observer_bandwidth == 3 * c.k1                  # three times the sliding dynamics
    assert c.observer_delay == plant.measurement_delay
    assert c.model_gain == pytest.approx(plant.force_constant / plant.mass / c.length_unit)
    assert c.model_damping == pytest.approx(plant.viscous / plant.mass)
    for law in CONTROLLER_NAMES:       # one estimator per node: every law runs on it
        assert realistic.controller(axis, law).estimator == c.estimator


def test_targets_of_the_issue_are_met(afsmc):
    assert np.mean([m["ATE_um"] for m in afsmc.values()]) <= ATE_TARGET_UM
    assert max(m["TV_A_per_s"] for m in afsmc.values()) <= TV_TARGET_A_PER_S
    assert max(m["peak_current_A"] for m in afsmc.values()) < 10.0


def test_the_observer_is_what_removes_the_chattering(realistic, afsmc):
    # the issue's finding: on these encoders with the backward difference, AFSMC chatters
    difference = run_case(with_estimator(realistic, "difference"), "circle", "afsmc").metrics
    assert difference["TV_A_per_s"] > 10 * TV_TARGET_A_PER_S      # measured ~7 kA/s
    assert afsmc["circle"]["TV_A_per_s"] < difference["TV_A_per_s"] / 50


@pytest.mark.parametrize("mass_change", [-0.5, 0.5])
def test_realistic_preset_holds_with_50_percent_mass_error(realistic, mass_change):
    for law in ("pid_ff", "afsmc"):
        plants = [realistic.plant(a) for a in "xy"]
        plants = [p._replace(mass_uncertainty=mass_change * p.mass) for p in plants]
        m = run_case(realistic, "four_leaf", law, *plants).metrics
        assert m["ATE_um"] < ATE_TARGET_UM, (law, m["ATE_um"])
        assert m["TV_A_per_s"] < TV_TARGET_A_PER_S, (law, m["TV_A_per_s"])


def test_noise_is_seeded_so_runs_repeat(realistic):
    a = run_case(realistic, "star", "sat_phi").trace
    b = run_case(realistic, "star", "sat_phi").trace
    np.testing.assert_array_equal(a, b)
    nodes = {node: dict(values) for node, values in realistic.nodes.items()}
    nodes["/stage"]["noise_seed"] = realistic.nodes["/stage"]["noise_seed"] + 1
    other = run_case(dataclasses.replace(realistic, nodes=nodes), "star", "sat_phi").trace
    assert not np.array_equal(a, other)
