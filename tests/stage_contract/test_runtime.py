"""stage_contract.runtime: real-time scheduling of a loop's thread, and the env a graph
hands to its node processes."""
import json
import os
import subprocess
import sys
import threading

import pytest

from stage_contract.runtime import (RT_PRIORITY_ENV, enter_realtime, realtime_thread,
                                    rt_priority_from_env, set_thread_normal,
                                    set_thread_realtime, thread_scheduling)


def in_thread(work):
    """``work()`` on a new thread (its scheduling is its own); its result."""
    result = {}
    thread = threading.Thread(target=lambda: result.update(value=work()))
    thread.start()
    thread.join()
    return result["value"]


def test_fifo_is_set_for_the_calling_thread_only_and_undone():
    def work():
        state = enter_realtime(37)
        if state["refused"]:
            return state, None
        during = thread_scheduling()
        set_thread_normal()
        return state, (during, thread_scheduling())

    before = thread_scheduling()
    state, seen = in_thread(work)
    if state["refused"]:
        pytest.skip(f"SCHED_FIFO is not permitted on this machine: {state['refused']}")
    during, after = seen
    assert state["set"] and state["policy"] == "SCHED_FIFO" and state["priority"] == 37
    assert during == {"policy": "SCHED_FIFO", "priority": 37}
    assert after == {"policy": "SCHED_OTHER", "priority": 0}
    assert thread_scheduling() == before            # this thread never changed


def test_the_context_manager_restores_normal_scheduling():
    def work():
        with realtime_thread(20) as state:
            inside = thread_scheduling()
        return state, inside, thread_scheduling()

    state, inside, after = in_thread(work)
    if state["refused"]:
        pytest.skip(f"SCHED_FIFO is not permitted on this machine: {state['refused']}")
    assert inside["policy"] == "SCHED_FIFO"
    assert after["policy"] == "SCHED_OTHER"


REFUSED = """
import json, os, resource
from stage_contract.runtime import enter_realtime     # imported first: nobody cannot read it
resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
if os.getuid() == 0:
    os.setgid(65534); os.setuid(65534)      # nobody: no CAP_SYS_NICE, no rtprio
told = []
print(json.dumps([enter_realtime(50, told.append), told]))
"""


def test_without_permission_it_is_refused_with_the_way_to_allow_it():
    result = subprocess.run([sys.executable, "-c", REFUSED], capture_output=True, text=True,
                            env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert result.returncode == 0, result.stderr
    state, told = json.loads(result.stdout)
    assert not state["set"] and state["policy"] == "SCHED_OTHER"
    assert "not permitted" in state["refused"] and "CAP_SYS_NICE" in state["refused"]
    assert told == [f"real-time scheduling refused, running at normal priority: "
                    f"{state['refused']}"]


def test_priority_zero_changes_nothing_and_bad_priorities_are_refused():
    before = thread_scheduling()
    assert set_thread_realtime(0) is None
    assert enter_realtime(0)["set"] is False
    assert thread_scheduling() == before
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="not in 1-99"):
            set_thread_realtime(bad)


@pytest.mark.parametrize("text, value", [("", 0), ("  ", 0), ("0", 0), ("50", 50), ("99", 99)])
def test_the_priority_a_graph_hands_its_node_processes(text, value):
    assert rt_priority_from_env({RT_PRIORITY_ENV: text}) == value
    assert rt_priority_from_env({}) == 0


@pytest.mark.parametrize("text", ["high", "1.5", "-3", "100"])
def test_a_bad_priority_in_the_environment_is_an_error(text):
    with pytest.raises(ValueError, match=RT_PRIORITY_ENV):
        rt_priority_from_env({RT_PRIORITY_ENV: text})
