"""Test-session set-up: DDS stays on this machine, on a ROS domain of its own.

Every test session claims a free ROS_DOMAIN_ID (a lock file per id, so two sessions
on one host never share a domain) and sets ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
before anything imports rclpy, so no test sends traffic beyond loopback.
"""
import fcntl
import os
import tempfile

_LOCK = None


def _claim_domain_id(first: int = 150, last: int = 230) -> int:
    global _LOCK
    for domain in range(first, last + 1):
        path = os.path.join(tempfile.gettempdir(), f"xystage-ros-domain-{domain}.lock")
        handle = open(path, "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _LOCK = handle  # held for the whole session
        return domain
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {first}..{last}")


os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
os.environ["ROS_DOMAIN_ID"] = str(_claim_domain_id())
