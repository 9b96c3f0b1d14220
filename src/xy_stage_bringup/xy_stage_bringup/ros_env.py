"""Keep DDS on this machine: LOCALHOST discovery and a ROS domain of our own.

No rclpy import here, so this can run before anything initialises ROS.

Which domain ids work: Fast DDS (the Jazzy default RMW) derives its UDP ports from the
domain id with the RTPS formula ``port = 7400 + 250 * domain + offset`` (offsets 0..11 plus
2 per participant). The multicast discovery port of domain 232 is 65400; of domain 233 it
would be 65650 > 65535, and Fast DDS fails inside ``rclpy.init`` ("Calculated port number
is too high"). rcl reads a negative ROS_DOMAIN_ID as "the default" and silently runs on
domain 0. So the valid ids are exactly 0..232, the range ROS 2 documents for Linux; ids
102..214 put some participants' unicast ports into Linux's ephemeral range (32768-60999),
which ROS documents as "may clash with an ephemeral port now and then", not as invalid.
"""
from __future__ import annotations

import argparse
import fcntl
import os
import tempfile

DOMAIN_ID_MIN = 0
DOMAIN_ID_MAX = 232          # 7400 + 250 * 232 = 65400 <= 65535; 233 overflows (see above)

_HELD = []


class DomainError(ValueError):
    """A ROS domain id that Fast DDS cannot use on this host; the message says which and why."""


def check_domain_id(value, source: str = "--domain-id ") -> int:
    """``value`` (an int or its text) as a domain id in 0..232, else ``DomainError``;
    ``source`` starts the message (what was given)."""
    text = str(value).strip()
    try:
        domain = int(text)
    except ValueError:
        raise DomainError(f"{source}{text!r} is not a whole number; a ROS domain id is "
                          f"{DOMAIN_ID_MIN}..{DOMAIN_ID_MAX}") from None
    if not DOMAIN_ID_MIN <= domain <= DOMAIN_ID_MAX:
        raise DomainError(f"{source}{domain} is outside {DOMAIN_ID_MIN}..{DOMAIN_ID_MAX}: "
                          "Fast DDS derives its ports from it (7400 + 250 x id must stay below "
                          "65536) and rcl reads a negative id as domain 0")
    return domain


def domain_id_arg(text: str) -> int:
    """argparse ``type=`` of every ``--domain-id``: exits 2 with one line on a bad id."""
    try:
        return check_domain_id(text, source="")
    except DomainError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def environment_domain_id() -> int | None:
    """ROS_DOMAIN_ID of the environment, validated; None when it is unset or empty (rcl
    reads an empty value as unset too)."""
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return None
    return check_domain_id(text, "ROS_DOMAIN_ID in the environment: ")


def requested_domain(explicit: int | None) -> tuple[int | None, str]:
    """The domain a command should use and where it comes from: ``explicit`` (--domain-id)
    if given, else ROS_DOMAIN_ID if set, else (None, ...): claim a free one."""
    if explicit is not None:
        return check_domain_id(explicit), "--domain-id"
    from_env = environment_domain_id()
    if from_env is not None:
        return from_env, "ROS_DOMAIN_ID of the environment"
    return None, "a free one on this host"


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


class DomainInUse:
    """While held: this process runs a graph on ``domain`` (a lock file per domain id, so a
    second ``xystage run`` on the same domain on this host is refused at once, exactly,
    whatever DDS discovery has seen yet). Released by ``release()`` or when the process
    ends, however it ends; the node processes of a run do not inherit it."""

    def __init__(self, domain: int):
        path = os.path.join(tempfile.gettempdir(), f"xystage-run-on-domain-{domain}.lock")
        # read-only: a lock file another user created stays usable (flock needs no write;
        # O_CREAT on another user's file in /tmp can be refused by fs.protected_regular)
        try:
            self.fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except PermissionError:
            self.fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(self.fd)
            self.fd = None
        self.path = path

    @property
    def held(self) -> bool:
        return self.fd is not None

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


def isolate(domain_id: int | None = None, discovery_range: str = "LOCALHOST") -> int:
    """Set ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID for this process and its children.
    ``domain_id`` None: claim a free one. A domain id outside 0..232 raises DomainError."""
    if domain_id is not None:
        domain_id = check_domain_id(domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = discovery_range
    if discovery_range == "LOCALHOST":
        os.environ.pop("ROS_STATIC_PEERS", None)
    if domain_id is None:
        domain_id = claim_domain_id()
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    return domain_id
