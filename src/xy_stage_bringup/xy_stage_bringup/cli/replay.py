"""``xystage replay``: republish a recorded bag on its original topics (``replay.cmd_replay``)."""
from __future__ import annotations

import argparse

from xy_stage_bringup.ros_env import domain_id_arg

NAME = "replay"
HELP = "republish a recorded bag on its original topics"
DESCRIPTION = None


def topics(text: str) -> str:
    """``replay --topics``: each topic at most once (empty entries are refused by replay)."""
    selection = [t.strip() for t in text.split(",") if t.strip()]
    twice = list(dict.fromkeys(t for t in selection if selection.count(t) > 1))
    if twice:
        raise argparse.ArgumentTypeError(f"topic {', '.join(twice)} given twice")
    return text


def add_arguments(parser) -> None:
    parser.add_argument("bag", help="a rosbag2 folder or .mcap file, or a run folder (its bag/)")
    pace = parser.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=float, default=None,
                      help="speed factor, finite and > 0 (default 1: real speed; 0 is --fast)")
    pace.add_argument("--fast", action="store_true", help="as fast as possible")
    parser.add_argument("--topics", type=topics,
                        help="comma-separated topics, each once (default: all)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--domain-id", type=domain_id_arg, default=None,
                        help="ROS_DOMAIN_ID to publish on (default: $ROS_DOMAIN_ID if set, "
                             "else a free one; printed at the start)")
    parser.add_argument("--discovery-range", default="LOCALHOST",
                        choices=("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT"),
                        help="ROS_AUTOMATIC_DISCOVERY_RANGE (default LOCALHOST: this machine only)")


def run(args) -> int:
    # replay imports rclpy: loaded here so that the commands without ROS start without it
    from xy_stage_bringup.replay import cmd_replay
    return cmd_replay(args)
