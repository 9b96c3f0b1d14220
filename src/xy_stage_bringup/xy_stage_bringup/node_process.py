"""One node of ``xystage run --processes`` in its own process, tied to the run that started it.

    python -m xy_stage_bringup.node_process PARENT_PID MODULE [ROS ARGS...]

Before the node module runs (as ``__main__``, with ``sys.argv`` = [MODULE, ROS ARGS...]),
the process asks Linux for SIGTERM when its parent dies (``prctl(PR_SET_PDEATHSIG)``), then
checks that the parent is still PARENT_PID (it may have died before the request was made).
So a ``kill -9`` of the run ends its nodes too (SIGTERM: each node stops as on Ctrl-C), and
they can never live on to publish into a later run on the same domain.

Done here, at the start of the new interpreter, not in a ``preexec_fn``: the run forks
while DDS threads run, and a ``preexec_fn`` is not safe in a process with threads.
PDEATHSIG follows the thread that forked, not the process: the run starts its nodes
from its main thread, which lives as long as the run.
"""
from __future__ import annotations

import ctypes
import os
import runpy
import signal
import sys

PR_SET_PDEATHSIG = 1          # <linux/prctl.h>


def tie_to_parent(parent_pid: int, sig: int = signal.SIGTERM) -> bool:
    """Ask for ``sig`` when the parent dies; False if it is gone already. Elsewhere than
    Linux only the check is made."""
    if not sys.platform.startswith("linux"):
        return os.getppid() == parent_pid
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        error = ctypes.get_errno()
        raise OSError(error, f"prctl(PR_SET_PDEATHSIG): {os.strerror(error)}")
    return os.getppid() == parent_pid


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or not argv[0].isdigit():
        sys.exit("usage: python -m xy_stage_bringup.node_process PARENT_PID MODULE [ARGS...]")
    parent, module, rest = int(argv[0]), argv[1], argv[2:]
    if not tie_to_parent(parent):
        sys.exit(f"{module}: the run that started it (pid {parent}) is gone; not starting")
    sys.argv = [module, *rest]
    runpy.run_module(module, run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()
