"""The `tuned` preset: the reference stage with the current loop on, and an AFSMC design that
tracks better and chatters less than FSMC-sgn and FSMC-sat at the same k1 and current limit
(docs/tuned_preset.md). Targets of the issue: mean ATE <= 5 um, TV <= 500 A/s per contour."""
import numpy as np
import pytest

from contour_planner.contours import CONTOUR_NAMES
from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.presets import NODE_SCHEMAS, load_preset
from xy_stage_sim.parameters import AXIS_PARAMETERS

CURRENT_LOOP = ("resistance", "inductance", "back_emf", "current_bandwidth", "voltage_limit")
ATE_TARGET_UM = 5.0
TV_TARGET_A_PER_S = 500.0


@pytest.fixture(scope="module")
def tuned():
    return load_preset("tuned")


@pytest.fixture(scope="module")
def results(tuned):
    cases, _ = run_batch(tuned)
    return {(r.contour, r.controller): r.metrics for r in cases}


def test_current_loop_is_on_with_default_parameters(tuned):
    stage = tuned.nodes["/stage"]
    for axis in "xy":
        assert stage[f"{axis}.current_loop"] is True
        assert tuned.plant(axis).current_loop
        for name in CURRENT_LOOP:
            assert stage[f"{axis}.{name}"] == AXIS_PARAMETERS[name]["default"], name


def test_same_physics_contours_and_timing_as_reference(tuned):
    reference = load_preset("reference")
    assert tuned.sample_time == reference.sample_time == 0.001
    assert tuned.substeps == reference.substeps == 10
    assert tuned.nodes["/planner"] == reference.nodes["/planner"]
    different = {k for k in NODE_SCHEMAS["/stage"]
                 if tuned.nodes["/stage"][k] != reference.nodes["/stage"][k]}
    assert different == {"x.current_loop", "y.current_loop"}
    for axis in "xy":
        ref, new = reference.controller(axis), tuned.controller(axis)
        # the plant-derived constants of design.md §5.4-5.5 and the limit are the reference's
        for name in ("disturbance_bound", "eta", "theta_g_initial", "theta_g_floor",
                     "current_limit", "length_unit", "sample_time", "boundary_layer"):
            assert getattr(new, name) == getattr(ref, name), name


@pytest.mark.parametrize("axis", ["x", "y"])
def test_tuned_constants_follow_their_derivation(tuned, axis):
    c = tuned.controller(axis)
    eta_d = c.disturbance_bound + c.eta
    phi = eta_d * c.sample_time                       # boundary layer of the fuzzy switch
    assert c.psi_breakpoint == 0.0
    assert c.psi_zero_width == pytest.approx(phi, rel=1e-12)
    assert c.psi_slope == pytest.approx(4.0 / phi, rel=1e-12)
    assert c.k1 * c.sample_time == pytest.approx(0.1)
    assert c.r1 == c.r3 == pytest.approx(0.1 / c.sample_time**2)
    assert c.bound_f == pytest.approx(5.0 * c.disturbance_bound, rel=1e-12)
    assert c.bound_p == pytest.approx(eta_d, rel=1e-12)
    assert c.position_width == c.position_universe / 4
    assert c.velocity_width == c.velocity_universe / 4


@pytest.mark.parametrize("axis", ["x", "y"])
def test_the_other_laws_follow_their_rules(tuned, axis):
    c, plant = tuned.controller(axis), tuned.plant(axis)
    phi = (c.disturbance_bound + c.eta) * c.sample_time
    assert c.phi_boundary_layer == pytest.approx(phi, rel=1e-12) == c.psi_zero_width  # sat_phi
    assert c.position_bandwidth == c.k1                                        # pid_ff
    assert c.velocity_bandwidth == 4 * c.position_bandwidth
    assert c.velocity_integral_corner == c.velocity_bandwidth / 4
    unit = c.length_unit
    assert c.model_gain == pytest.approx(plant.force_constant / plant.mass / unit, rel=1e-12)
    assert c.model_damping == pytest.approx(plant.viscous / plant.mass, rel=1e-12)
    assert tuned.nodes[f"/{axis}/controller"]["estimator"] == "difference"      # exact sensing


def test_sat_with_afsmcs_boundary_layer_is_the_fair_sat(results):
    """sat_phi (sat at Delta = Phi) chatters as little as AFSMC; AFSMC still tracks better
    (its adaptive switch), so the gain over sat at the reference Delta is mostly smoothness."""
    def mean(law, key):
        return np.mean([results[(c, law)][key] for c in CONTOUR_NAMES])
    assert mean("sat_phi", "TV_A_per_s") < 2 * mean("afsmc", "TV_A_per_s")
    assert mean("sat_phi", "TV_A_per_s") < mean("sat", "TV_A_per_s") / 100
    assert mean("afsmc", "ATE_um") < mean("sat_phi", "ATE_um") < mean("sat", "ATE_um")


def test_afsmc_tracks_better_and_chatters_less_than_sgn_and_sat(results):
    def mean(law, key):
        return np.mean([results[(c, law)][key] for c in CONTOUR_NAMES])
    for law in ("sgn", "sat"):
        assert mean("afsmc", "ATE_um") < mean(law, "ATE_um")
        for contour in CONTOUR_NAMES:
            assert results[(contour, "afsmc")]["TV_A_per_s"] < results[(contour, law)]["TV_A_per_s"]
            assert results[(contour, "afsmc")]["HF_mA"] < results[(contour, law)]["HF_mA"]


def test_targets_of_the_issue_are_met(results):
    ate = [results[(c, "afsmc")]["ATE_um"] for c in CONTOUR_NAMES]
    tv = [results[(c, "afsmc")]["TV_A_per_s"] for c in CONTOUR_NAMES]
    assert np.mean(ate) <= ATE_TARGET_UM
    assert max(tv) <= TV_TARGET_A_PER_S
    assert max(results[(c, "afsmc")]["peak_current_A"] for c in CONTOUR_NAMES) < 10.0


@pytest.mark.parametrize("law", ["sgn", "sat"])
def test_sgn_and_sat_run_at_the_tuned_slope_and_current_limit(law):
    """What the batch engine ran: s = -(k1 e + e') with the tuned k1, |u| within the limit."""
    from xy_stage_analysis.batch import contour_reference, run_case

    tuned = load_preset("tuned")
    k1, limit = tuned.controller("x").k1, tuned.controller("x").current_limit
    case = run_case(tuned, "circle", law)
    reference, _ = contour_reference(tuned, "circle")
    unit = tuned.controller("x", law).length_unit
    e = (case.column("ref_x") - case.column("meas_x")) / unit
    e_dot = (reference[:, 2] - case.column("vx")) / unit
    assert np.allclose(case.column("s_x"), -(k1 * e + e_dot), rtol=1e-9, atol=1e-9)
    assert not np.allclose(case.column("s_x"), -(10.0 * e + e_dot), rtol=1e-3, atol=1e-3)
    assert np.abs(case.column("u_x")).max() <= limit
