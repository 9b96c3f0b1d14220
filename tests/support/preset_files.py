"""Preset files for tests: the reference preset scaled to short, small contours."""
from contour_planner.contours import SIZE_PARAMETERS
from xy_stage_analysis.presets import load_preset


def write_short_preset(directory, duration: float = 0.3, ramp: float = 0.1, name="short",
                       speed: float = 1.0):
    """The reference preset with a short, small contour (same physics and gains): the
    speeds stay those of the 10 s reference contours (a few mm/s to 20 mm/s) times ``speed``."""
    reference = load_preset("reference").path.read_text()
    scale = speed * duration / 10.0
    text = reference.replace("    duration: 10.0 ", f"    duration: {duration} ").replace(
        "    ramp_time: 0.5 ", f"    ramp_time: {ramp} ")
    for size in SIZE_PARAMETERS:     # every contour's sizes (the reference lists its own)
        line = f"    {size.name}: {size.default}\n"
        scaled = f"    {size.name}: {size.default * scale!r}\n"
        if line in text:
            text = text.replace(line, scaled)
        else:                        # a size the reference leaves at its default
            end = text.index("\n", text.index(f"    ramp_time: {ramp} ")) + 1
            text = text[:end] + scaled + text[end:]
    assert text != reference
    path = directory / f"{name}.yaml"
    path.write_text(text)
    return path


SENSING = {"encoder_resolution": "1.0e-7", "position_noise": "5.0e-9", "measurement_delay": "1"}


def write_sensing_preset(directory, name="sensing", encoder=True):
    """The short preset as a real stage measures it: 0.1 um encoders (unless not
    ``encoder``), 5 nm RMS of seeded position noise and one sample of transport delay on
    both axes, and every law on the observer (which knows the delay)."""
    text = write_short_preset(directory, name=name).read_text()
    sensing = SENSING if encoder else {k: v for k, v in SENSING.items()
                                       if k != "encoder_resolution"}
    lines = "".join(f"      {key}: {value}\n" for key, value in sensing.items())
    for friction in ("      static_friction: 0.24\n", "      static_friction: 0.20\n"):
        assert text.count(friction) == 1
        text = text.replace(friction, friction + lines)
    text = text.replace("/stage:\n  ros__parameters:\n",
                        "/stage:\n  ros__parameters:\n    noise_seed: 7\n")
    estimator = "    estimator: difference                   # the drive's reading\n"
    assert text.count(estimator) == 2
    text = text.replace(estimator, "    estimator: observer\n").replace(
        "    observer_delay: 0\n", "    observer_delay: 1\n")
    path = directory / f"{name}.yaml"
    path.write_text(text)
    return path
