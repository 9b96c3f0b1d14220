"""Ablation of the `tuned` preset: the effect of each change, one at a time.

    .venv/bin/python bench/tune_ablation.py [--json FILE]

Every variant is built in memory from ``config/reference.yaml`` with the PMSM current loop
switched on (the baseline), by copying a group of controller parameters from
``config/tuned.yaml`` (so the ablation always measures the preset's own values). For each
variant the 4 contours are run with FSMC-sgn, FSMC-sat and AFSMC (the batch engine, as
``xystage batch``): sgn and sat share every constant of the variant except the switching
term, i.e. they run at the same k1, current limit, universes and adaptation rates.

Prints Markdown tables: baseline; each change alone; the changes applied cumulatively; the
full design with each change left out; finer splits; scans around the tuned values; and the
tuned preset on changed plants (what-ifs, not part of the design). Columns: mean over the
contours of ATE [µm] and TV [A/s] (and the worst contour's TV) per controller.
"""
from __future__ import annotations

import argparse
import copy
import json

import numpy as np

from xy_stage_analysis.batch import run_batch
from xy_stage_analysis.presets import Preset, load_preset

# name -> the controller parameters (both axes) that the change copies from tuned.yaml
CHANGES = {
    "k1": ("k1",),
    "switch": ("psi_breakpoint", "psi_slope", "psi_zero_width"),
    "universes": ("position_universe", "position_width", "velocity_universe", "velocity_width"),
    "f_adapt": ("r1", "bound_f"),
    "p_adapt": ("r3", "bound_p"),
}
LABELS = {
    "k1": "k1 = 100 1/s (k1 Ts = 0.1)",
    "switch": "fuzzy-switch boundary layer (b = 0, w = Phi, a = 4/Phi; Phi = eta_D Ts)",
    "universes": "universes: x in +-25 mm (sigma 6.25), x' in +-20 mm/s (sigma 5)",
    "f_adapt": "theta_f adaptation: r1 = 0.1/Ts^2, M_f = 5 D",
    "p_adapt": "theta_p adaptation: r3 = 0.1/Ts^2, M_p = eta_D",
}
# finer splits of the groups above (applied alone on the baseline, or on the full design)
SPLITS = {
    "psi_breakpoint = 0 only": ("baseline", ("psi_breakpoint",)),
    "r1 only (M_f = 20)": ("baseline", ("r1",)),
    "M_f only (r1 = 0.08)": ("baseline", ("bound_f",)),
    "r3 only (M_p = 80)": ("baseline", ("r3",)),
}
LAWS = ("sgn", "sat", "afsmc")


def baseline(reference: Preset) -> Preset:
    """The reference preset with the PMSM current loop on both axes."""
    nodes = copy.deepcopy(reference.nodes)
    for axis in "xy":
        nodes["/stage"][f"{axis}.current_loop"] = True
    return Preset("reference+current_loop", reference.path, nodes)


def with_parameters(base: Preset, tuned: Preset, names, label: str, extra=None) -> Preset:
    """``base`` with the controller parameters ``names`` taken from ``tuned`` (both axes)."""
    nodes = copy.deepcopy(base.nodes)
    for axis in "xy":
        node = f"/{axis}/controller"
        for name in names:
            nodes[node][name] = tuned.nodes[node][name]
        for name, value in (extra or {}).get(axis, {}).items():
            nodes[node][name] = value
    return Preset(label, base.path, nodes)


def summarise(preset: Preset, laws=LAWS) -> dict:
    results, _ = run_batch(preset, controllers=laws)
    out = {}
    for law in laws:
        metrics = [r.metrics for r in results if r.controller == law]
        out[law] = {"ATE_um": float(np.mean([m["ATE_um"] for m in metrics])),
                    "TV_A_per_s": float(np.mean([m["TV_A_per_s"] for m in metrics])),
                    "TV_max_A_per_s": float(max(m["TV_A_per_s"] for m in metrics))}
    return out


def row(label: str, summary: dict) -> str:
    cells = [label]
    for law in LAWS:
        if law in summary:
            s = summary[law]
            cells.append(f"{s['ATE_um']:.3f}")
            cells.append(f"{s['TV_A_per_s']:.1f} ({s['TV_max_A_per_s']:.1f})")
        else:
            cells += ["", ""]
    return "| " + " | ".join(cells) + " |"


HEADER = ("| variant | sgn ATE [µm] | sgn TV mean (max) [A/s] | sat ATE [µm] "
          "| sat TV mean (max) [A/s] | afsmc ATE [µm] | afsmc TV mean (max) [A/s] |\n"
          "|---|---:|---:|---:|---:|---:|---:|")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="also write every summary to this JSON file")
    args = parser.parse_args(argv)

    reference, tuned = load_preset("reference"), load_preset("tuned")
    base = baseline(reference)
    everything = tuple(n for names in CHANGES.values() for n in names)
    record = {}

    def report(label, preset, laws=LAWS):
        summary = summarise(preset, laws)
        record[label] = summary
        print(row(label, summary))

    print("### Baseline and each change alone\n")
    print(HEADER)
    report("reference (ideal current source)", reference)
    report("baseline: reference + current loop", base)
    for key, names in CHANGES.items():
        report(f"+ {LABELS[key]} alone", with_parameters(base, tuned, names, key))

    print("\n### Cumulative (in the order above)\n")
    print(HEADER)
    applied: tuple[str, ...] = ()
    for key, names in CHANGES.items():
        applied += names
        report(f"+ {key} (cumulative)", with_parameters(base, tuned, applied, "cum-" + key))

    print("\n### Full design with one change left out\n")
    print(HEADER)
    report("tuned (all changes)", with_parameters(base, tuned, everything, "tuned"))
    for key, names in CHANGES.items():
        kept = tuple(n for n in everything if n not in names)
        report(f"tuned without {key}", with_parameters(base, tuned, kept, "no-" + key))

    print("\n### Finer splits and checks\n")
    print(HEADER)
    for label, (_on, names) in SPLITS.items():
        report(label, with_parameters(base, tuned, names, label))
    phi = {a: {"boundary_layer": tuned.nodes[f"/{a}/controller"]["psi_zero_width"]} for a in "xy"}
    report("tuned, FSMC-sat with Delta = Phi = eta_D Ts",
           with_parameters(base, tuned, everything, "sat-phi", phi), ("sat",))
    r2 = {a: {"r2": 1e4} for a in "xy"}
    report("tuned with r2 = 1e4", with_parameters(base, tuned, everything, "r2", r2), ("afsmc",))
    mp = {a: {"bound_p": 80.0} for a in "xy"}
    report("tuned with M_p = 80", with_parameters(base, tuned, everything, "mp", mp), ("afsmc",))

    print("\n### Scans around the tuned values (AFSMC, all other values tuned)\n")
    print(HEADER)
    for scale in (0.25, 0.3, 0.5, 2.0):
        extra = {}
        for a in "xy":
            phi = scale * tuned.nodes[f"/{a}/controller"]["psi_zero_width"]
            extra[a] = {"psi_zero_width": phi, "psi_slope": 4.0 / phi}
        report(f"Phi = {scale} eta_D Ts", with_parameters(base, tuned, everything, "phi", extra),
               ("afsmc",))
    for rate in (1e4, 1e6, 3e6):
        extra = {a: {"r1": rate, "r3": rate} for a in "xy"}
        report(f"r1 = r3 = {rate:g}", with_parameters(base, tuned, everything, "rate", extra),
               ("afsmc",))
    for k1 in (50.0, 200.0, 300.0):
        extra = {a: {"k1": k1} for a in "xy"}
        report(f"k1 = {k1:g}", with_parameters(base, tuned, everything, "k1", extra))

    print("\n### The tuned preset off its design point (plant changed; controllers as tuned)\n")
    print(HEADER)
    what_ifs = {
        "ideal current source (current_loop false)": {"current_loop": False},
        "mass +30 % (mass_uncertainty)": {"mass_uncertainty": 0.3},
        "current-loop bandwidth 300 Hz": {"current_bandwidth": 300.0},
        "encoder 0.1 µm (velocity by backward difference)": {"encoder_resolution": 1e-7},
        "encoder 1 µm": {"encoder_resolution": 1e-6},
    }
    for label, change in what_ifs.items():
        nodes = copy.deepcopy(tuned.nodes)
        for a in "xy":
            for name, value in change.items():
                if name == "mass_uncertainty":
                    value = value * nodes["/stage"][f"{a}.mass"]
                nodes["/stage"][f"{a}.{name}"] = value
        report(label, Preset(label, tuned.path, nodes))

    if args.json:
        with open(args.json, "w") as f:
            json.dump(record, f, indent=2)
            f.write("\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
