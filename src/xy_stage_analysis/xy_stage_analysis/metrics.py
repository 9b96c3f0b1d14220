"""Tracking and chattering metrics (Eq. 41-42 and design.md §6). Plain numpy, no ROS.

All metrics use the control samples k = 1..n (t = Ts ... T); k = 0 is left out.
"""
from __future__ import annotations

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


def tracking_metrics(reference: np.ndarray, actual: np.ndarray, current: np.ndarray,
                     sample_time: float, contour=None) -> dict:
    """Metrics of one run.

    reference, actual: (n+1, 2) positions y_m and x of both axes at t_k [m];
    current: (n+1, 2) current commands u_k = i_q* [A]; contour: the reference path
    (anything with ``distance(points)``) for the contour error.
    """
    error = np.linalg.norm(reference[1:] - actual[1:], axis=1)
    n = error.size
    duration = n * sample_time
    u = current[1:]
    metrics = {
        "ATE_um": float(error.mean() * 1e6),                       # Eq. 41
        "TESD_um": float(error.std() * 1e6),                       # Eq. 42 (population)
        "max_error_um": float(error.max() * 1e6),
        "TV_A_per_s": sum(total_variation_rate(current[:, a], duration) for a in range(2)),
        "HF_mA": float(np.hypot(high_frequency_rms(u[:, 0], sample_time),
                                high_frequency_rms(u[:, 1], sample_time)) * 1e3),
        "peak_current_A": float(np.abs(u).max()),
        "samples": n,
    }
    if contour is not None:
        distance = contour.distance(actual[1:])
        metrics["contour_error_um"] = float(distance.mean() * 1e6)
        metrics["max_contour_error_um"] = float(distance.max() * 1e6)
    return metrics
