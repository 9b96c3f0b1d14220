"""The Rerun recording of a run, read back with Rerun's own reader (rerun.chunk.RrdReader):
its entities, the static names and colours of every series, the contour error against the
batch engine's, the blueprint's views, and the same content from a live-style stream."""
import dataclasses
import math

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rc

from stage_contract import topics
from xy_stage_analysis import rerun_sink
from xy_stage_analysis.bag import typestore
from xy_stage_analysis.batch import columns, run_case
from xy_stage_bringup.graph import RunOptions, run_graph
from xy_stage_analysis.presets import load_preset
from xy_stage_analysis.rerun_sink import (AXIS_COLOUR, CONTOUR_ERROR_COLOUR, REFERENCE_COLOUR,
                                         Collector, RerunSink, closest_points,
                                         error_colours, error_magnification, nice_ceiling,
                                         rrd_from_bag)


def rgba(colour) -> int:
    r, g, b = (int(c) for c in colour)
    return (r << 24) | (g << 16) | (b << 8) | 255


def read_recording(path) -> dict:
    """entity -> {"static": {component: value}, "time": [s], "tick": [...], component: [...]}
    of the recording store of an .rrd file, temporal rows sorted by tick."""
    entities: dict[str, dict] = {}
    for chunk in rc.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        entry = entities.setdefault(chunk.entity_path, {"static": {}, "rows": []})
        columns = {n: batch.column(n) for n in batch.schema.names if ":" in n}
        if chunk.is_static:
            entry["static"].update({n: c.to_pylist()[-1] for n, c in columns.items()})
            continue
        time = batch.column("time").cast(pa.int64()).to_numpy() / 1e9
        tick = batch.column("tick").to_numpy()
        values = {n: c.to_pylist() for n, c in columns.items()}
        for i in range(batch.num_rows):
            entry["rows"].append((int(tick[i]), float(time[i]),
                                  {n: v[i] for n, v in values.items()}))
    for entry in entities.values():
        entry["rows"].sort(key=lambda row: row[0])
    return entities


def scalars(entities: dict, entity: str) -> tuple[np.ndarray, np.ndarray]:
    rows = entities[entity]["rows"]
    return (np.array([t for _, t, _ in rows]),
            np.array([v["Scalars:scalars"][0] for _, _, v in rows]))


def read_blueprint(path, store: int = 0) -> dict:
    """The views of the ``store``-th blueprint in the file: space origin -> (class, display
    name); and the visual bounds of its 2D views."""
    reader = rc.RrdReader(path)
    views, bounds = {}, []
    for chunk in reader.stream(store=reader.blueprints()[store]):
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if "ViewBlueprint:space_origin" in names:
            origin = batch.column("ViewBlueprint:space_origin").to_pylist()[-1][0]
            views[origin] = (batch.column("ViewBlueprint:class_identifier").to_pylist()[-1][0],
                             batch.column("ViewBlueprint:display_name").to_pylist()[-1][0])
        if "VisualBounds2D:range" in names:
            bounds.append(batch.column("VisualBounds2D:range").to_pylist()[-1][0])
    return {"views": views, "bounds": bounds}


@pytest.fixture(scope="module")
def star_run(short_preset, tmp_path_factory):
    """A short lockstep star run with AFSMC, recording.rrd written as ``xystage run`` does."""
    out = tmp_path_factory.mktemp("rerun") / "star"
    opts = RunOptions(preset=load_preset(short_preset), contour="star", controller="afsmc",
                      out=out, rerun="file", progress=False)
    summary = run_graph(opts)
    assert summary["outcome"] == "finished", summary
    return opts, summary, out


@pytest.fixture(scope="module")
def star_recording(star_run):
    return read_recording(star_run[2] / "recording.rrd")


def test_recording_has_every_view_entity(star_run, star_recording):
    _, summary, _ = star_run
    ticks = summary["ticks"] + 1
    temporal = ["/xy/stage/actual", "/xy_magnified/stage/actual", "/contour_error"]
    for axis in topics.AXES:
        temporal += [f"/position/{axis}", f"/position/reference/{axis}",
                     f"/tracking_error/{axis}", f"/current/{axis}", f"/adaptation/s/{axis}",
                     *(f"/adaptation/{n}/{axis}" for n in rerun_sink.THETA_NORMS)]
    for entity in temporal:
        assert len(star_recording[entity]["rows"]) == ticks, entity
    for entity in ("/xy/stage/reference", "/xy/stage/grid", "/xy/stage/grid_labels",
                   "/xy/stage/colour_bar", "/xy_magnified/stage/reference"):
        assert star_recording[entity]["static"], entity
        assert not star_recording[entity]["rows"], entity
    assert not any(e.startswith("/timing") and star_recording[e]["rows"]
                   for e in star_recording)                    # lockstep: no timing


def test_every_series_is_named_and_coloured_per_axis(star_recording):
    def style(entity):
        static = star_recording[entity]["static"]
        return static["SeriesLines:names"][0], static["SeriesLines:colors"][0]

    for axis in topics.AXES:
        own = rgba(AXIS_COLOUR[axis])
        assert style(f"/position/{axis}") == (f"{axis} actual", own)
        assert style(f"/position/reference/{axis}") == (f"{axis} reference",
                                                        rgba(REFERENCE_COLOUR[axis]))
        assert style(f"/tracking_error/{axis}") == (axis, own)
        assert style(f"/current/{axis}") == (f"{axis} i_q*", own)
        assert style(f"/adaptation/s/{axis}") == (f"{axis} s", own)
        for norm in rerun_sink.THETA_NORMS:
            assert style(f"/adaptation/{norm}/{axis}") == (axis, own)
    assert style("/contour_error") == ("contour error", rgba(CONTOUR_ERROR_COLOUR))
    assert rgba(AXIS_COLOUR["x"]) != rgba(AXIS_COLOUR["y"])
    # a reference is wider than its axis's actual line, drawn below it (path order)
    static = star_recording["/position/reference/x"]["static"]
    assert static["SeriesLines:widths"][0] > star_recording["/position/x"]["static"][
        "SeriesLines:widths"][0]
    assert "/position/reference/x" < "/position/x"


def test_contour_error_equals_the_batch_engine(star_run, star_recording, short_preset):
    _, summary, _ = star_run
    preset = load_preset(short_preset)
    batch = run_case(preset, "star", "afsmc")
    expected = preset.contour("star").distance(columns(batch.trace, "x", "y")) * 1e6
    t, recorded = scalars(star_recording, "/contour_error")
    np.testing.assert_allclose(t, batch.column("t"), rtol=0, atol=1e-12)   # stored in ns
    np.testing.assert_allclose(recorded, expected, rtol=0, atol=1e-9)
    assert recorded[1:].mean() == pytest.approx(batch.metrics["contour_error_um"], rel=1e-12)
    assert recorded[1:].mean() == pytest.approx(summary["contour_error_um"], rel=1e-12)
    assert recorded.max() > 1.0                       # there is an error to look at
    # the actual path is coloured by it, on the scale its colour bar shows
    rows = star_recording["/xy/stage/actual"]["rows"]
    scale = nice_ceiling(expected.max())
    colours = [v["LineStrips2D:colors"][0] for _, _, v in rows]
    assert colours == [rgba(tuple(c)) for c in error_colours(expected, scale)]
    labels = star_recording["/xy/stage/colour_bar_labels"]["static"]["Points2D:labels"]
    assert labels == ["0", f"{scale:g} µm"]


def test_tracking_error_and_position_are_the_trace(star_recording, short_preset):
    batch = run_case(load_preset(short_preset), "star", "afsmc")
    for axis in topics.AXES:
        _, position = scalars(star_recording, f"/position/{axis}")
        _, error = scalars(star_recording, f"/tracking_error/{axis}")
        np.testing.assert_allclose(position, batch.column(axis) * 1e3, rtol=0, atol=1e-12)
        np.testing.assert_allclose(error, (batch.column(f"ref_{axis}") - batch.column(axis)) * 1e6,
                                   rtol=0, atol=1e-9)
        _, s = scalars(star_recording, f"/adaptation/s/{axis}")
        np.testing.assert_allclose(s, batch.column(f"s_{axis}"), rtol=1e-12, atol=1e-12)


def test_theta_norms_show_their_change_from_t0(star_run, star_recording):
    from xy_stage_analysis.bag import read_messages
    _, _, out = star_run
    for axis in topics.AXES:
        states = [m for _, _, m in read_messages(out / "bag",
                                                 {topics.controller_state_topic(axis)})]
        for norm in rerun_sink.THETA_NORMS:
            norms = np.array([getattr(m, f"{norm}_norm") for m in states])
            _, change = scalars(star_recording, f"/adaptation/{norm}/{axis}")
            np.testing.assert_allclose(change, norms - norms[0], rtol=0, atol=1e-9)
            assert change[0] == 0.0


def test_xy_view_has_y_up_and_a_margin(star_recording, star_run):
    out = star_run[2]
    for view in ("/xy", "/xy_magnified"):
        assert star_recording[f"{view}/stage"]["static"]["Transform3D:scale"] == [[1, -1, 1]]
    blueprint = read_blueprint(out / "recording.rrd")
    assert len(blueprint["bounds"]) == 2
    (strip,) = star_recording["/xy/stage/reference"]["static"]["LineStrips2D:strips"]
    path = np.array(strip)
    for bounds in blueprint["bounds"]:
        x0, x1 = bounds["x_range"]
        top, bottom = -bounds["y_range"][1], -bounds["y_range"][0]   # mirrored: view y = -y
        size = np.ptp(path, axis=0).max()
        assert x0 < path[:, 0].min() - 0.1 * size and x1 > path[:, 0].max() + 0.1 * size
        assert top < path[:, 1].min() - 0.1 * size and bottom > path[:, 1].max() + 0.1 * size


def test_blueprint_views(star_run):
    views = read_blueprint(star_run[2] / "recording.rrd")["views"]
    assert views["/xy"][0] == "2D" and "contour error" in views["/xy"][1]
    assert views["/xy_magnified"][0] == "2D"
    for origin in ("/position", "/tracking_error", "/contour_error", "/current", "/adaptation/s",
                   "/adaptation/theta_f", "/adaptation/theta_g", "/adaptation/theta_p"):
        assert views[origin][0] == "TimeSeries", origin
    assert "µm" in views["/contour_error"][1] and "mm/s" in views["/adaptation/s"][1]
    assert "/timing/delay" not in views


def test_a_live_stream_has_the_same_blueprint_and_values(star_run, star_recording, tmp_path):
    """The live sink (RerunSink.for_run, as ``--rerun spawn|URL`` makes it), fed the bag's
    messages in blocks of 250 ticks, sends what the .rrd of the bag holds."""
    from rosbags.rosbag2 import Reader
    opts, _, out = star_run
    live = tmp_path / "live.rrd"
    sink = RerunSink.for_run(dataclasses.replace(opts, rerun=str(live)), recording_name="live")
    sink.flush_every = 50
    with Reader(out / "bag") as reader:
        for connection, _, data in reader.messages():
            if connection.topic in sink.topics:
                sink.add(connection.topic, bytes(data))
    sink.close()
    streamed = read_recording(live)
    for entity in ("/contour_error", "/position/x", "/tracking_error/y", "/current/x",
                   "/adaptation/theta_p/y"):
        t_live, v_live = scalars(streamed, entity)
        t_file, v_file = scalars(star_recording, entity)
        np.testing.assert_array_equal(t_live, t_file)
        np.testing.assert_allclose(v_live, v_file, rtol=0, atol=1e-12)
    assert set(read_blueprint(live)["views"]) == set(read_blueprint(out / "recording.rrd")["views"])


def diagnostics_cdr(stamp_ns: int, values: dict) -> bytes:
    store = typestore()
    KeyValue = store.types["diagnostic_msgs/msg/KeyValue"]
    Status = store.types["diagnostic_msgs/msg/DiagnosticStatus"]
    Array = store.types["diagnostic_msgs/msg/DiagnosticArray"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    status = Status(level=0, name="xy_stage_sim: drive bridge", message="running",
                    hardware_id="xy_stage_sim",
                    values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    msg = Array(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                              frame_id=""), status=[status])
    return bytes(store.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def test_timing_from_diagnostics_gets_its_views(star_run, tmp_path):
    """A real-time run's /diagnostics (round trip, latency, late commands) become series
    over time, and the blueprint gains their views, also for a sink not told in advance."""
    from rosbags.rosbag2 import Reader
    _, _, out = star_run
    rrd = tmp_path / "timing.rrd"
    sink = RerunSink(str(rrd), recording_name="timing", sample_time=0.001, flush_every=100)
    with Reader(out / "bag") as reader:
        for connection, _, data in reader.messages():
            if connection.topic in sink.topics:
                sink.add(connection.topic, bytes(data))
    late = [0, 3, 7]
    for i, count in enumerate(late):
        sink.add(topics.DIAGNOSTICS, diagnostics_cdr(
            (100 * i) * 1_000_000, {"late_commands": count, "drive_round_trip_p50_us": 250 + i,
                                    "mode": "realtime", "fault": ""}))
    sink.close()
    recording = read_recording(rrd)
    t, values = scalars(recording, "/timing/count/late_commands")
    np.testing.assert_allclose(t, [0.0, 0.1, 0.2])
    assert values.tolist() == late
    assert scalars(recording, "/timing/delay/round_trip_p50")[1].tolist() == [250, 251, 252]
    assert recording["/timing/count/late_commands"]["static"]["SeriesLines:names"] == [
        "late commands"]
    # the blueprint sent when the timing showed up (the file keeps the first one too)
    blueprints = [read_blueprint(rrd, i)["views"]
                  for i in range(len(rc.RrdReader(rrd).blueprints()))]
    assert len(blueprints) == 2
    (views,) = [v for v in blueprints if "/timing/delay" in v]
    assert views["/timing/delay"][0] == views["/timing/count"][0] == "TimeSeries"
    assert set(views) > {"/xy", "/contour_error", "/adaptation/s"}


def test_resim_recording_has_the_same_views_without_theta(lockstep_run, tmp_path):
    """xystage resim writes NaN theta norms (the batch engine has none): no theta views."""
    from xy_stage_analysis.resim import resimulate
    summary = resimulate(lockstep_run, controller="afsmc", out=tmp_path / "resim", rerun=True)
    recording = read_recording(tmp_path / "resim" / "recording.rrd")
    _, error = scalars(recording, "/contour_error")
    assert error[1:].mean() == pytest.approx(summary["contour_error_um"], rel=1e-12)
    views = read_blueprint(tmp_path / "resim" / "recording.rrd")["views"]
    assert "/xy" in views and "/contour_error" in views and "/adaptation/s" in views
    assert "/adaptation/theta_f" not in views


def test_a_bag_without_a_run_folder_is_drawn_without_contour_error(star_run, tmp_path):
    import shutil
    bag = tmp_path / "bag"
    shutil.copytree(star_run[2] / "bag", bag)          # no params.yaml beside it
    assert rrd_from_bag(bag, tmp_path / "bare.rrd") > 0
    recording = read_recording(tmp_path / "bare.rrd")
    assert len(recording["/position/x"]["rows"]) == star_run[1]["ticks"] + 1
    assert "/contour_error" not in recording or not recording["/contour_error"]["rows"]
    assert recording["/xy/stage/reference"]["static"]["LineStrips2D:strips"]


# ---------------------------------------------------------------- the functional core

@pytest.mark.parametrize("name", ["star", "circle", "four_leaf", "window"])
def test_closest_points_are_at_the_contour_error(name):
    contour = load_preset("reference").contour(name)
    rng = np.random.default_rng(1)
    path = contour.sample(np.linspace(0, contour.duration, 400))[:, :2]
    points = path + rng.normal(scale=3e-4, size=path.shape)
    nearest = closest_points(contour, points)
    np.testing.assert_allclose(np.linalg.norm(points - nearest, axis=1),
                               contour.distance(points), rtol=0, atol=1e-12)
    np.testing.assert_allclose(contour.distance(nearest), 0.0, atol=1e-12)
    # with the setpoints: the segment followed; never nearer than the whole path's point
    followed = closest_points(contour, points, path)
    assert np.all(np.linalg.norm(points - followed, axis=1) >= contour.distance(points) - 1e-15)


def test_the_followed_segment_ignores_the_crossing_line():
    contour = load_preset("reference").contour("star")
    t = np.linspace(0, contour.duration, 20001)
    path = contour.sample(t)[:, :2]
    # on the path itself the contour error is 0 everywhere, and so is the followed distance
    np.testing.assert_allclose(np.linalg.norm(path - closest_points(contour, path, path),
                                              axis=1), 0.0, atol=1e-12)
    # a point 0.1 mm off a line near a crossing: the whole path's nearest point may be on
    # the other line, the followed one is on its own line, 0.1 mm away
    lines = contour.primitives
    a, b = np.asarray(lines[0].start), np.asarray(lines[0].end)
    for other in lines[2:-1]:
        c, d = np.asarray(other.start), np.asarray(other.end)
        m = np.array([[b[0] - a[0], c[0] - d[0]], [b[1] - a[1], c[1] - d[1]]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        u, v = np.linalg.solve(m, c - a)
        if 0.05 < u < 0.95 and 0 < v < 1:
            crossing = a + u * (b - a)
            normal = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
            point = crossing + 1e-4 * normal + 1e-4 * (b - a) / np.linalg.norm(b - a)
            followed = closest_points(contour, point[None], crossing[None])
            assert np.linalg.norm(point - followed[0]) == pytest.approx(1e-4, rel=1e-9)
            assert contour.distance(point[None])[0] < 1e-4
            return
    pytest.fail("no crossing found on the star")


def test_error_colours_run_from_green_to_red_and_clip():
    colours = error_colours(np.array([0.0, 50.0, 100.0, 250.0, np.nan]), 100.0)
    assert colours.dtype == np.uint8
    assert tuple(colours[0]) == rerun_sink.ERROR_COLOUR_STOPS[0][1]
    assert tuple(colours[1]) == rerun_sink.ERROR_COLOUR_STOPS[1][1]
    assert tuple(colours[2]) == tuple(colours[3]) == rerun_sink.ERROR_COLOUR_STOPS[2][1]
    assert tuple(colours[4]) == tuple(colours[0])


@pytest.mark.parametrize("value, ceiling", [(159.1, 200.0), (61.0, 100.0), (0.21, 0.25),
                                            (2.0, 2.0), (4207.8, 5000.0), (1.0, 1.0)])
def test_nice_ceiling(value, ceiling):
    assert nice_ceiling(value) == pytest.approx(ceiling)


@pytest.mark.parametrize("size, worst, factor", [(0.025, 159e-6, 20.0), (0.025, 250e-6, 10.0),
                                                 (0.025, 0.004, 1.0), (0.025, 0.0, 1.0),
                                                 (0.05, 5e-6, 1000.0)])
def test_error_magnification_draws_the_worst_error_at_most_at_its_share(size, worst, factor):
    assert error_magnification(size, worst) == factor
    if worst > 0 and factor > 1:
        assert factor * worst <= rerun_sink.ERROR_SHARE * size
        assert 2.5 * factor * worst > rerun_sink.ERROR_SHARE * size


def test_collector_holds_a_missing_command_and_times_from_the_first_setpoint():
    store = typestore()
    T = store.types
    header = lambda ns: T["std_msgs/msg/Header"](  # noqa: E731
        stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
    collector = Collector(sample_time=0.001)
    for k in range(3, 8):
        state = T["sensor_msgs/msg/JointState"](header=header(k * 10**6), name=["x", "y"],
                                                position=np.array([k * 1e-3, -k * 1e-3]),
                                                velocity=np.zeros(2), effort=np.zeros(2))
        collector.add(topics.JOINT_STATES,
                      bytes(store.serialize_cdr(state, "sensor_msgs/msg/JointState")))
        if k >= 4:
            setpoint = T["stage_interfaces/msg/ContourSetpoint"](
                header=header(k * 10**6), tick=k, x=0.0, y=0.0, vx=0.0, vy=0.0, ax=0.0, ay=0.0,
                contour="star", last=False)
            collector.add(topics.SETPOINT, bytes(store.serialize_cdr(
                setpoint, "stage_interfaces/msg/ContourSetpoint")))
        for axis in topics.AXES:
            if axis == "y" and k == 6:
                continue                                   # y did not answer tick 6
            command = T["stage_interfaces/msg/AxisCommand"](header=header(k * 10**6), tick=k,
                                                            current=float(k), force=0.0)
            collector.add(topics.command_topic(axis), bytes(store.serialize_cdr(
                command, "stage_interfaces/msg/AxisCommand")))
    assert collector.take() is None                       # nothing 5 ticks old yet
    rows = collector.take(final=True)
    assert rows.tick.tolist() == [4, 5, 6, 7]
    np.testing.assert_allclose(rows.t, [0.0, 0.001, 0.002, 0.003])
    assert rows.current[:, 0].tolist() == [4.0, 5.0, 6.0, 7.0]
    assert rows.current[:, 1].tolist() == [4.0, 5.0, 5.0, 7.0]     # held
    np.testing.assert_allclose(rows.position[:, 1], [-4e-3, -5e-3, -6e-3, -7e-3])
    assert np.isnan(rows.s).all()                         # no controller states: NaN
    assert math.isclose(collector.sample_time, 0.001)


def test_a_full_disk_is_an_os_error_and_leaves_no_recording(star_run, tmp_path):
    # Rerun's own file sink hung in close() on a full disk: the recording is made in memory
    # and written whole, so a full disk is a plain ENOSPC and nothing is left
    import errno
    from pathlib import Path
    from support.disk_tools import tiny_tmpfs

    with tiny_tmpfs(tmp_path / "tiny", size="64k") as folder:
        with pytest.raises(OSError) as caught:
            rrd_from_bag(star_run[2] / "bag", folder / "recording.rrd")
        assert caught.value.errno == errno.ENOSPC
        assert list(Path(folder).iterdir()) == []
