"""Process set-up for real-time work, without ROS (the drive emulator runs without rclpy;
``stage_contract.ros`` re-exports it for the nodes)."""
from __future__ import annotations

import gc
import os
from contextlib import contextmanager

# The priority a real-time loop asks for by default: what ros2_control's controller
# manager gives its main thread (SCHED_FIFO, 50 of 1-99), on any kernel.
DEFAULT_RT_PRIORITY = 50
RT_PRIORITY_ENV = "XYSTAGE_RT_PRIORITY"   # how a graph tells its node processes
HOW_TO_ALLOW = ("allow it with CAP_SYS_NICE or an rtprio limit: e.g. "
                "'@realtime - rtprio 99' in /etc/security/limits.conf, "
                "'docker run --cap-add=sys_nice --ulimit rtprio=99'")


def freeze_heap() -> None:
    """Call once before real-time work: every object alive now (modules, nodes, compiled
    kernels: ~140 000 in a graph process) is moved out of the garbage collector's reach.
    A full collection over them stops the process for 20-80 ms, two or three times in a
    10 s run (as many 1 kHz ticks missed); with them frozen it takes ~0.1 ms. Objects made
    later are collected as usual."""
    gc.collect()
    gc.freeze()


def set_thread_realtime(priority: int) -> str | None:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99; 0: leave it as it
    is). Returns None once set, else why it could not be (the thread then keeps its
    normal scheduling: the caller says so and goes on).

    A FIFO thread runs as soon as it is runnable, before every normal thread of the
    machine (other programs, this process's DDS threads), and wakes from its timed waits
    without timer slack; it blocks between ticks, so it takes no more CPU than before
    (and the kernel's real-time throttling keeps 5 % of each second for the rest).
    Threads it creates inherit the policy."""
    if priority == 0:
        return None
    if not 1 <= priority <= 99:
        raise ValueError(f"real-time priority {priority} is not in 1-99 (0: off)")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return f"SCHED_FIFO {priority} not permitted for this user ({HOW_TO_ALLOW})"
    except (OSError, AttributeError) as exc:    # not Linux, or no such policy here
        return f"SCHED_FIFO {priority} not available: {exc}"
    return None


def set_thread_normal() -> None:
    """Back to SCHED_OTHER (always allowed)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def thread_scheduling() -> dict:
    """The calling thread's policy and priority, for a run's summary."""
    try:
        policy = os.sched_getscheduler(0)
        priority = os.sched_getparam(0).sched_priority
    except (OSError, AttributeError):
        return {"policy": "unknown", "priority": 0}
    name = {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR",
            os.SCHED_OTHER: "SCHED_OTHER"}.get(policy, str(policy))
    return {"policy": name, "priority": priority}


def enter_realtime(priority: int, warn=None) -> dict:
    """``set_thread_realtime(priority)``, and what is in effect after it (for a summary):
    ``thread_scheduling()`` plus the priority asked for, ``refused`` (why not, or '') and
    ``set`` (whether this call put the thread under FIFO: then ``set_thread_normal()``
    undoes it). ``warn(text)`` is told if it was refused; the caller goes on either way."""
    refused = set_thread_realtime(priority)
    if refused and warn is not None:
        warn(f"real-time scheduling refused, running at normal priority: {refused}")
    return {**thread_scheduling(), "requested_priority": priority, "refused": refused or "",
            "set": bool(priority) and not refused}


@contextmanager
def realtime_thread(priority: int, warn=None):
    """``enter_realtime`` for the ``with`` block (it yields its result), then back to
    normal scheduling."""
    state = enter_realtime(priority, warn)
    try:
        yield state
    finally:
        if state["set"]:
            set_thread_normal()


def rt_priority_from_env(environ=os.environ) -> int:
    """The priority a graph asked its node processes for (``XYSTAGE_RT_PRIORITY``; 0 when
    unset)."""
    text = environ.get(RT_PRIORITY_ENV, "").strip()
    if not text:
        return 0
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"{RT_PRIORITY_ENV}={text!r} is not an integer 0-99") from None
    if not 0 <= value <= 99:
        raise ValueError(f"{RT_PRIORITY_ENV}={value} is not in 0-99")
    return value
