"""Keep DDS on this machine: LOCALHOST discovery and a ROS domain of our own.

No rclpy import here, so this can run before anything initialises ROS.
"""
from __future__ import annotations

import fcntl
import os
import tempfile

_HELD = []


def claim_domain_id(first: int = 100, last: int = 230) -> int:
    """A ROS_DOMAIN_ID that no other xy-stage process on this host holds (a lock file per
    id, held until this process exits)."""
    for domain in range(first, last + 1):
        path = os.path.join(tempfile.gettempdir(), f"xystage-ros-domain-{domain}.lock")
        handle = open(path, "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _HELD.append(handle)
        return domain
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {first}..{last}")


def isolate(domain_id: int | None = None, discovery_range: str = "LOCALHOST") -> int:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID for this process and its children."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    if discovery_range == "LOCALHOST":
        os.environ.pop("ROS_STATIC_PEERS", None)
    if domain_id is None:
        domain_id = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    return domain_id
