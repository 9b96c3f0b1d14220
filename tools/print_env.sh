#!/usr/bin/env bash
# `make env`: the exports that let another ROS 2 Jazzy process on this machine see the
# project's interfaces (stage_interfaces) and packages as built into .venv/.
#   eval "$(make -s env)"
# The .venv build is for its own Python (3.11, the wheels' ABI). A ROS 2 install with another
# Python (Jazzy on Ubuntu 24.04 uses 3.12) builds the packages itself instead:
#   source /opt/ros/jazzy/setup.bash && colcon build && source install/setup.bash
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv="$root/.venv"
site=$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
cat <<END
export AMENT_PREFIX_PATH="$venv\${AMENT_PREFIX_PATH:+:\$AMENT_PREFIX_PATH}"
export PYTHONPATH="$site\${PYTHONPATH:+:\$PYTHONPATH}"
export LD_LIBRARY_PATH="$venv/lib\${LD_LIBRARY_PATH:+:\$LD_LIBRARY_PATH}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
END
