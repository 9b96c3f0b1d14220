"""The `realistic` preset around its design point: what the sensing and the observer change.

    .venv/bin/python bench/sensing_scan.py [--json FILE]

Every variant is the realistic preset (config/realistic.yaml) with a few parameters
changed in memory, run on the four contours with every law (the batch engine, as
``xystage batch``). Prints Markdown tables, one row per variant, with the mean over the
contours of ATE [µm] and TV [A/s] (and the worst contour's TV) per law:

1. the estimator: the drive's backward difference against the observer, on the same
   sensing (and exact sensing, i.e. `tuned`, for reference);
2. the observer bandwidth w_o around the design rule w_o = 3 k1 = 300 rad/s;
3. the noise: other seeds (the spread of one preset's numbers) and other noise levels;
4. a transport delay of one sample, with and without the observer knowing it.

Also the observer alone, open loop (no law): the RMS of the velocity estimate's error
caused by the encoder and the noise, against the backward difference's, per w_o.
"""
from __future__ import annotations

import argparse
import copy
import json
import math

import numpy as np

from afsmc_controller.controller import CONTROLLER_NAMES
from afsmc_controller.estimator import estimate, initial_estimator_state, record_input
from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.presets import Preset, load_preset
from xy_stage_sim.plant import V, X, initial_sensor, initial_state, measure, plant_step


def variant(base: Preset, label: str, stage=None, controller=None) -> Preset:
    """``base`` with per-axis stage parameters and controller parameters replaced."""
    nodes = copy.deepcopy(base.nodes)
    for name, value in (stage or {}).items():
        if name == "noise_seed":
            nodes["/stage"][name] = value
            continue
        for axis in "xy":
            nodes["/stage"][f"{axis}.{name}"] = value
    for name, value in (controller or {}).items():
        for axis in "xy":
            nodes[f"/{axis}/controller"][name] = value
    return Preset(label, base.path, nodes)


def summarise(preset: Preset) -> dict:
    results, _ = run_batch(preset)
    out = {}
    for law in CONTROLLER_NAMES:
        metrics = [r.metrics for r in results if r.controller == law]
        out[law] = {"ATE_um": float(np.mean([m["ATE_um"] for m in metrics])),
                    "TV_A_per_s": float(np.mean([m["TV_A_per_s"] for m in metrics])),
                    "TV_max_A_per_s": float(max(m["TV_A_per_s"] for m in metrics))}
    return out


def table(title: str, rows: dict) -> str:
    lines = [f"### {title}", "", "| variant | " + " | ".join(
        f"{law} ATE [µm] | {law} TV mean (max) [A/s]" for law in CONTROLLER_NAMES) + " |",
        "|---|" + "---:|" * (2 * len(CONTROLLER_NAMES))]
    for label, result in rows.items():
        cells = []
        for law in CONTROLLER_NAMES:
            m = result[law]
            cells += [f"{m['ATE_um']:.3f}", f"{m['TV_A_per_s']:.1f} ({m['TV_max_A_per_s']:.1f})"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def observer_noise(realistic: Preset, bandwidths) -> list[tuple[float, float, float]]:
    """(w_o, RMS velocity error of the backward difference, of the observer) [mm/s] from
    the sensing alone: the x axis driven open loop (1 A plus a 2 Hz ripple of 0.6 A, so the
    speed varies between about 4 and 9 mm/s), read exactly and with the preset's sensor."""
    plant = realistic.plant("x")
    exact = plant._replace(encoder_resolution=0.0, position_noise=0.0, measurement_delay=0)
    ts = realistic.sample_time
    rows = []
    for bandwidth in bandwidths:
        nodes = copy.deepcopy(realistic.nodes)
        nodes["/x/controller"]["observer_bandwidth"] = bandwidth
        ctrl = Preset("scan", realistic.path, nodes).controller("x")
        est = {name: initial_estimator_state(ctrl) for name in ("exact", "read")}
        state, sensors = initial_state(0.0), {"exact": initial_sensor(), "read": initial_sensor()}
        errors = {"difference": [], "observer": []}
        previous = 0.0
        for k in range(3000):
            current = 1.0 + 0.6 * math.sin(2 * math.pi * 2.0 * k * ts)
            v_hat = {}
            for name, p in (("exact", exact), ("read", plant)):
                y, y_dot = measure(p, state, sensors[name], k, ts)
                v_hat[name] = estimate(ctrl, est[name], y, y_dot)[1]
                record_input(ctrl, est[name], current)
            if k >= 300:
                exact_difference = (state[X] - previous) / ts
                errors["difference"].append(y_dot - exact_difference)
                errors["observer"].append(v_hat["read"] - v_hat["exact"])
            previous = state[X]
            plant_step(plant, state, current, 0.0, k * ts, ts, realistic.substeps)
        assert state[V] > 0.0
        rms = {n: 1e3 * float(np.sqrt(np.mean(np.square(e)))) for n, e in errors.items()}
        rows.append((bandwidth, rms["difference"], rms["observer"]))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="write every number to this file")
    args = parser.parse_args()
    realistic = load_preset("realistic")
    k1 = realistic.controller("x").k1
    report = {}

    estimator = {
        "tuned: exact sensing, drive's velocity (exact)": summarise(load_preset("tuned")),
        "realistic sensing, backward difference": summarise(
            variant(realistic, "difference", controller={"estimator": "difference"})),
        "realistic: sensing + observer (w_o = 3 k1)": summarise(realistic),
    }
    bandwidth = {f"w_o = {w:g} rad/s ({w / k1:g} k1)": summarise(
        variant(realistic, f"w_o {w}", controller={"observer_bandwidth": float(w)}))
        for w in (100, 150, 300, 600, 1000)}
    noise = {f"noise seed {seed}": summarise(variant(realistic, f"seed {seed}",
                                                     stage={"noise_seed": seed}))
             for seed in (1, 2, 3)}
    noise.update({f"noise {sigma * 1e9:g} nm RMS": summarise(
        variant(realistic, f"noise {sigma}", stage={"position_noise": sigma}))
        for sigma in (0.0, 2e-8)})
    noise["encoder 1 µm (noise 5 nm)"] = summarise(
        variant(realistic, "1 um", stage={"encoder_resolution": 1e-6}))
    delay = {
        "delay 1 sample, observer told (observer_delay 1)": summarise(variant(
            realistic, "delay", stage={"measurement_delay": 1}, controller={"observer_delay": 1})),
        "delay 1 sample, observer not told": summarise(
            variant(realistic, "delay", stage={"measurement_delay": 1})),
    }
    for title, rows in (("Estimator (same sensing)", estimator),
                        ("Observer bandwidth (every law)", bandwidth),
                        ("Noise and encoder", noise), ("Transport delay", delay)):
        print(table(title, rows))
        report[title] = rows

    noise_rows = observer_noise(realistic, (100.0, 150.0, 300.0, 600.0, 1000.0))
    print("### Velocity estimate's error from the sensing alone (x axis, open loop)\n")
    print("| w_o [rad/s] | backward difference RMS [mm/s] | observer RMS [mm/s] | ratio |")
    print("|---:|---:|---:|---:|")
    for w, diff, obs in noise_rows:
        print(f"| {w:g} | {diff:.4f} | {obs:.4f} | {diff / obs:.1f} |")
    report["observer noise"] = noise_rows
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
