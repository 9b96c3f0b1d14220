"""Tracking and chattering metrics (Eq. 41-42 and design.md §6). Plain numpy, no ROS.

All metrics use the control samples k = 1..n (t = Ts ... T); k = 0 is left out.

``METRICS`` is the one table of them: the key of each in a metrics dict (and in
summary.json, table.json, sweep.json), its names and unit for people, and how it is
computed. ``tracking_metrics`` evaluates it; the report, the sweep, the re-simulation's
comparison, the command line's summaries and the Rerun view take their titles and units
from it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

HF_CUTOFF_HZ = 50.0


def high_frequency_rms(u: np.ndarray, sample_time: float, cutoff: float = HF_CUTOFF_HZ) -> float:
    """RMS of the part of ``u`` above ``cutoff`` Hz, from the FFT of the whole record.

    By Parseval, a one-sided bin k (0 < k < n/2) holds 2 |U_k|^2 / n^2 of the mean square
    (the Nyquist bin of an even n holds |U_k|^2 / n^2).
    """
    n = u.size
    spectrum = np.fft.rfft(u)
    freqs = np.fft.rfftfreq(n, sample_time)
    weight = np.full(spectrum.size, 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    power = weight * np.abs(spectrum) ** 2 / n**2
    return float(np.sqrt(power[freqs > cutoff].sum()))


def total_variation_rate(u: np.ndarray, duration: float) -> float:
    """TV = sum_k |u_k - u_{k-1}| / T over k = 1..n (``u`` holds u_0..u_n)."""
    return float(np.abs(np.diff(u)).sum() / duration)


@dataclass(frozen=True)
class RunSignals:
    """What every metric is computed from, for one run."""

    error: np.ndarray           # (n,) tracking error |y_m - x| at k = 1..n [m]
    current: np.ndarray         # (n+1, 2) current commands u_k = i_q* of x, y at k = 0..n [A]
    sample_time: float          # Ts [s]
    distance: np.ndarray | None  # (n,) distance of x to the contour at k = 1..n [m], if known

    @property
    def duration(self) -> float:
        """T = n Ts [s]."""
        return self.error.size * self.sample_time


@dataclass(frozen=True)
class Metric:
    """One metric: ``key`` in a metrics dict, ``name`` (short, for one-line summaries),
    ``title`` (a table's row head), ``unit``, ``digits`` (decimals of a one-line summary),
    ``definition`` (in words, with its equation) and ``compute`` (``RunSignals`` -> value
    in ``unit``). ``needs_contour``: only computed when the contour is known."""

    key: str
    name: str
    title: str
    unit: str
    digits: int
    definition: str
    compute: Callable[[RunSignals], float]
    needs_contour: bool = False

    @property
    def label(self) -> str:
        """The title with its unit: ``ATE E_M [µm]``."""
        return f"{self.title} [{self.unit}]"

    @property
    def short_label(self) -> str:
        """The short name with its unit: ``ATE [µm]``."""
        return f"{self.name} [{self.unit}]"

    def text(self, value: float) -> str:
        """A value as a one-line summary writes it: ``ATE 1.234 µm``."""
        return f"{self.name} {value:.{self.digits}f} {self.unit}"


def _hf(signals: RunSignals) -> float:
    u = signals.current[1:]
    return float(np.hypot(high_frequency_rms(u[:, 0], signals.sample_time),
                          high_frequency_rms(u[:, 1], signals.sample_time)) * 1e3)


# in the order of a metrics dict (summary.json, table.json and sweep.json keep it)
METRICS = (
    Metric("ATE_um", "ATE", "ATE E_M", "µm", 3,
           "mean tracking error |y_m − x| over k = 1..n (Eq. 41)",
           lambda s: float(s.error.mean() * 1e6)),
    Metric("TESD_um", "TESD", "TESD E_STD", "µm", 3,
           "standard deviation of the tracking error, population (Eq. 42)",
           lambda s: float(s.error.std() * 1e6)),
    Metric("max_error_um", "max error", "max error", "µm", 3,
           "largest tracking error", lambda s: float(s.error.max() * 1e6)),
    Metric("TV_A_per_s", "TV", "TV of i_q*", "A/s", 1,
           "Σ|u_k − u_(k−1)|/T of the current command, summed over both axes",
           lambda s: sum(total_variation_rate(s.current[:, a], s.duration) for a in range(2))),
    Metric("HF_mA", "HF", f"HF of i_q* > {HF_CUTOFF_HZ:g} Hz", "mA", 1,
           f"RMS of the current command above {HF_CUTOFF_HZ:g} Hz, both axes in quadrature",
           _hf),
    Metric("peak_current_A", "peak current", "peak |i_q*|", "A", 3,
           "largest |u_k| of either axis", lambda s: float(np.abs(s.current[1:]).max())),
    Metric("contour_error_um", "contour error", "contour error", "µm", 3,
           "mean distance of x to the path", lambda s: float(s.distance.mean() * 1e6),
           needs_contour=True),
    Metric("max_contour_error_um", "max contour error", "max contour error", "µm", 3,
           "largest distance of x to the path", lambda s: float(s.distance.max() * 1e6),
           needs_contour=True),
)
METRIC = {metric.key: metric for metric in METRICS}

# the rows of the report's table, and the metrics of a run's one-line summary, the batch
# table and the re-simulation's comparison
REPORT_METRICS = ("ATE_um", "TESD_um", "contour_error_um", "max_error_um", "TV_A_per_s", "HF_mA")
SUMMARY_METRICS = ("ATE_um", "TESD_um", "contour_error_um", "TV_A_per_s", "HF_mA")


def tracking_metrics(reference: np.ndarray, actual: np.ndarray, current: np.ndarray,
                     sample_time: float, contour=None) -> dict:
    """Metrics of one run: every entry of ``METRICS`` (those that need the contour only
    with ``contour``), and ``samples`` (n).

    reference, actual: (n+1, 2) positions y_m and x of both axes at t_k [m];
    current: (n+1, 2) current commands u_k = i_q* [A]; contour: the reference path
    (anything with ``distance(points)``) for the contour error.
    """
    error = np.linalg.norm(reference[1:] - actual[1:], axis=1)
    distance = None if contour is None else contour.distance(actual[1:])
    signals = RunSignals(error, current, sample_time, distance)
    metrics = {m.key: m.compute(signals) for m in METRICS if not m.needs_contour}
    metrics["samples"] = error.size
    if contour is not None:
        metrics.update({m.key: m.compute(signals) for m in METRICS if m.needs_contour})
    return metrics


def summary_text(values: dict, keys=SUMMARY_METRICS) -> str:
    """The metrics of ``keys`` that ``values`` has, on one line: ``ATE 1.234 µm, TESD ...``."""
    return ", ".join(METRIC[k].text(values[k]) for k in keys if k in values)


def text_table(cases: list[dict], keys=SUMMARY_METRICS, width: int = 12) -> list[str]:
    """A fixed-width text table of ``cases`` (dicts with ``contour``, ``controller`` and the
    metrics): per metric a block, a row per contour, a column per controller, and the
    average over the contours when there are several."""
    contours = list(dict.fromkeys(c["contour"] for c in cases))
    controllers = list(dict.fromkeys(c["controller"] for c in cases))
    by_key = {(c["contour"], c["controller"]): c for c in cases}
    head = "".join(f"{name:>{width}}" for name in controllers)
    label = max([len(METRIC[key].label) for key in keys] + [len(c) + 2 for c in contours]) + 1
    lines = []
    for key in keys:
        lines += ["", f"{METRIC[key].label:<{label}}" + head]
        for contour in contours:
            row = [by_key[(contour, c)][key] for c in controllers]
            lines.append(f"  {contour:<{label - 2}}" + "".join(f"{v:>{width}.3f}" for v in row))
        if len(contours) > 1:
            means = [sum(by_key[(k, c)][key] for k in contours) / len(contours)
                     for c in controllers]
            lines.append(f"  {'average':<{label - 2}}" + "".join(f"{v:>{width}.3f}" for v in means))
    return lines
