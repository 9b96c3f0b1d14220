"""Metrics of design.md §6 on signals with known answers."""
import math

import numpy as np
import pytest

from contour_planner.contours import make_contour
from xy_stage_analysis.metrics import (METRIC, METRICS, REPORT_METRICS, SUMMARY_METRICS,
                                       high_frequency_rms, summary_text, total_variation_rate,
                                       tracking_metrics)

TS = 1e-3


def test_ate_and_tesd_follow_eq_41_42_and_skip_k0():
    n = 1000
    ref = np.zeros((n + 1, 2))
    actual = np.zeros((n + 1, 2))
    actual[1:, 0] = 3e-6
    actual[1:, 1] = np.where(np.arange(n) % 2 == 0, 4e-6, -4e-6)   # |e| = 5 um
    actual[0] = 1.0                                               # k = 0 is left out
    m = tracking_metrics(ref, actual, np.zeros((n + 1, 2)), TS)
    assert m["ATE_um"] == pytest.approx(5.0) and m["TESD_um"] == pytest.approx(0.0, abs=1e-9)
    actual[1::2, 0] = 0.0
    actual[1::2, 1] = 0.0                                         # |e| alternates 0 / 5 um
    m = tracking_metrics(ref, actual, np.zeros((n + 1, 2)), TS)
    assert m["ATE_um"] == pytest.approx(2.5) and m["TESD_um"] == pytest.approx(2.5)
    assert m["max_error_um"] == pytest.approx(5.0)


def test_total_variation_is_per_second():
    u = np.array([0.0, 1.0, -1.0, -1.0, 2.0])
    assert total_variation_rate(u, 4 * TS) == pytest.approx(6.0 / 0.004)


@pytest.mark.parametrize("freq,expected", [(120.0, 0.5 / math.sqrt(2)), (10.0, 0.0),
                                           (500.0, 0.5)])
def test_hf_rms_is_the_part_above_50_hz(freq, expected):
    t = np.arange(10000) * TS
    u = 2.0 + 0.5 * (np.cos(2 * math.pi * freq * t) if freq == 500.0
                     else np.sin(2 * math.pi * freq * t))
    assert high_frequency_rms(u, TS) == pytest.approx(expected, abs=1e-9)


def test_hf_combines_axes_in_quadrature_and_tv_sums_them():
    n = 10000
    t = np.arange(n + 1) * TS
    current = np.column_stack((0.3 * np.sin(2 * math.pi * 100 * t), 0.4 * np.sin(2 * math.pi * 200 * t)))
    m = tracking_metrics(np.zeros((n + 1, 2)), np.zeros((n + 1, 2)), current, TS)
    assert m["HF_mA"] == pytest.approx(1e3 * math.hypot(0.3, 0.4) / math.sqrt(2), rel=1e-3)
    tv = sum(np.abs(np.diff(current[:, a])).sum() for a in range(2)) / (n * TS)
    assert m["TV_A_per_s"] == pytest.approx(tv)
    assert m["peak_current_A"] == np.abs(current[1:]).max()


def test_contour_error_is_the_distance_to_the_path():
    circle = make_contour("circle")
    t = np.linspace(0, 10, 1001)
    ref = circle.sample(t)[:, 0:2]
    lagging = circle.sample(t - 0.01)[:, 0:2] * (1 + 1e-4)   # behind, and 2.5 um outside
    m = tracking_metrics(ref, lagging, np.zeros_like(ref), 0.01, circle)
    assert m["contour_error_um"] == pytest.approx(2.5, rel=1e-6)
    assert m["ATE_um"] > 10 * m["contour_error_um"]


def test_the_table_names_every_metric_once_in_micrometres_and_computes_it():
    keys = [m.key for m in METRICS]
    assert len(keys) == len(set(keys)) and set(REPORT_METRICS) | set(SUMMARY_METRICS) <= set(keys)
    for m in METRICS:
        assert "um" not in m.label and "um" not in m.unit
        assert m.key.endswith("_um") == (m.unit == "µm")
    circle = make_contour("circle")
    ref = circle.sample(np.linspace(0, 10, 101))[:, 0:2]
    assert list(tracking_metrics(ref, ref, np.zeros_like(ref), 0.1, circle)) == [
        *(m.key for m in METRICS if not m.needs_contour), "samples",
        *(m.key for m in METRICS if m.needs_contour)]
    assert METRIC["ATE_um"].label == "ATE E_M [µm]"
    line = summary_text({"ATE_um": 1.23456, "TV_A_per_s": 345.67, "samples": 3})
    assert line == "ATE 1.235 µm, TV 345.7 A/s"
