"""ROS packaging: a ``colcon build`` of ``src/`` gives the ament index entries and the
executables that ``ros2 run PACKAGE EXECUTABLE`` starts, and each of them starts its node.

There is no ``ros2`` CLI on the package index, so ``ros2 run``'s own look-up is done here
the way ros2run does it: the package's prefix from the ament index
(``ament_index_python.get_package_prefix``), then ``<prefix>/lib/<package>/<executable>``.
"""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy

REPO = Path(__file__).resolve().parents[1]
NODES = [   # (package, executable, ros args, the node it must start)
    ("xy_stage_sim", "stage_node", [], ("stage", "/")),
    ("xy_stage_drive", "bridge_node", ["-p", "expected_drive_id:=xy-emulator"],
     ("stage", "/")),                                    # no drive needed to start
    ("contour_planner", "planner_node", [], ("planner", "/")),
    ("afsmc_controller", "controller_node", ["-r", "__ns:=/x", "-p", "axis:=x"],
     ("controller", "/x")),
]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    """A colcon workspace holding a plain copy of the repository's ``src/``, built."""
    venv = Path(sys.prefix)
    colcon = venv / "bin" / "colcon"
    assert colcon.is_file(), "colcon is pinned in requirements.txt"
    ws = tmp_path_factory.mktemp("ws")
    # links are copied as links: src/ must stand on its own (no link out of it)
    shutil.copytree(REPO / "src", ws / "src", symlinks=True,
                    ignore=shutil.ignore_patterns("*.egg-info", "__pycache__"))
    env = {**os.environ, "AMENT_PREFIX_PATH": str(venv), "CMAKE_PREFIX_PATH": str(venv),
           "PATH": f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}"}
    build = subprocess.run(
        [str(colcon), "build", "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}",
         "-DBUILD_TESTING=OFF"], cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    return ws


def test_every_package_is_in_the_ament_index(workspace):
    for package in ("stage_interfaces", "stage_contract", "xy_stage_sim", "afsmc_controller",
                    "contour_planner", "xy_stage_analysis", "xy_stage_drive", "xy_stage_bringup"):
        marker = (workspace / "install" / package / "share" / "ament_index" / "resource_index"
                  / "packages" / package)
        assert marker.is_file(), package
    config = workspace / "install" / "xy_stage_analysis" / "share" / "xy_stage_analysis" / "config"
    assert {p.name for p in config.glob("*.yaml")} >= {"paper.yaml", "reference.yaml",
                                                       "tuned.yaml"}


@pytest.mark.parametrize("package, executable, ros_args, node", NODES,
                         ids=[n[1] for n in NODES])
def test_ros2_run_starts_the_node(workspace, package, executable, ros_args, node):
    from ament_index_python.packages import get_package_prefix

    install = workspace / "install"
    prefixes = [str(install / p) for p in sorted(os.listdir(install)) if (install / p).is_dir()]
    os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join(prefixes + [sys.prefix])
    try:
        prefix = Path(get_package_prefix(package))       # what `ros2 run` looks up
    finally:
        os.environ.pop("AMENT_PREFIX_PATH")
    program = prefix / "lib" / package / executable
    assert prefix.parent == install and program.is_file() and os.access(program, os.X_OK)
    # as a user runs it: in a shell that sourced the workspace's setup script
    command = " ".join(["source", str(install / "setup.bash"), "&&", "exec", str(program),
                        "--ros-args", *ros_args])
    process = subprocess.Popen(["bash", "-c", command], stdout=subprocess.DEVNULL,
                               stderr=subprocess.PIPE, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    observer = rclpy.create_node("packaging_observer", context=context)
    try:
        deadline = time.monotonic() + 30
        seen = set()
        while time.monotonic() < deadline and node not in seen and process.poll() is None:
            time.sleep(0.1)
            seen = set(observer.get_node_names_and_namespaces())
        assert node in seen, (process.poll(), seen)
    finally:
        observer.destroy_node()
        rclpy.shutdown(context=context)
        process.send_signal(signal.SIGINT)
        try:
            _, err = process.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            _, err = process.communicate()
    assert "Traceback" not in err, err
