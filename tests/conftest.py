"""Test-session set-up: DDS stays on this machine, on a ROS domain of its own.

Before anything imports rclpy, set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and claim a
free ROS_DOMAIN_ID (a lock file per id, so two sessions on one host never share one):
no test sends traffic beyond loopback.
"""
from xy_stage_bringup.ros_env import isolate

DOMAIN_ID = isolate(discovery_range="LOCALHOST")


import pytest  # noqa: E402  (after isolate: nothing may import rclpy first)

from support.preset_files import write_sensing_preset, write_short_preset  # noqa: E402
from xy_stage_analysis.presets import load_preset  # noqa: E402


@pytest.fixture(scope="session")
def short_preset(tmp_path_factory):
    return write_short_preset(tmp_path_factory.mktemp("preset"))


@pytest.fixture(scope="session")
def sensing_preset(tmp_path_factory):
    """``write_sensing_preset``: encoder, seeded noise, delay, the observer on."""
    return write_sensing_preset(tmp_path_factory.mktemp("sensing"))


@pytest.fixture(scope="session")
def smooth_sensing_preset(tmp_path_factory):
    """``sensing_preset`` without the encoder step: seeded noise, delay, the observer on."""
    return write_sensing_preset(tmp_path_factory.mktemp("smooth"), encoder=False)


@pytest.fixture
def make_preset(tmp_path):
    """``make_preset(duration=..., ramp=..., name=...)``: a scaled reference preset file."""
    return lambda **kwargs: write_short_preset(tmp_path, **kwargs)


@pytest.fixture(scope="session")
def lockstep_run(short_preset, tmp_path_factory):
    """One recorded lockstep graph run (short circle, FSMC-sat): its run folder."""
    from xy_stage_bringup.graph import RunOptions, run_graph
    out = tmp_path_factory.mktemp("lockstep") / "run"
    summary = run_graph(RunOptions(preset=load_preset(short_preset), contour="circle",
                                   controller="sat", out=out, rerun=None, progress=False))
    assert summary["outcome"] == "finished", summary
    return out
