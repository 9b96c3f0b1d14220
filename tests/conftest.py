"""Test-session set-up: DDS stays on this machine, on a ROS domain of its own.

Before anything imports rclpy, set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and claim a
free ROS_DOMAIN_ID (a lock file per id, so two sessions on one host never share one):
no test sends traffic beyond loopback.
"""
from xy_stage_bringup.ros_env import isolate

DOMAIN_ID = isolate(discovery_range="LOCALHOST")
