"""A KeyboardInterrupt at a chosen bytecode of one function (the interrupt-sweep tests).

A signal's KeyboardInterrupt can come between any two bytecodes; instead of sending
signals at random times (where they land differs from machine to machine), a sweep raises
one at every bytecode of the code under test in turn, with an opcode trace."""
from __future__ import annotations

import sys


class InterruptAt:
    """A trace that raises KeyboardInterrupt at the ``n``-th bytecode run by ``code``,
    until ``inside`` is set."""

    def __init__(self, n: int, code):
        self.n, self.code, self.count, self.inside = n, code, 0, False

    def __call__(self, frame, event, arg):
        if frame.f_code is not self.code:
            return None
        frame.f_trace_opcodes = True
        return self.local

    def local(self, frame, event, arg):
        if event == "opcode" and not self.inside:
            self.count += 1
            if self.count == self.n:
                raise KeyboardInterrupt
        return self.local


def interrupted_at(n: int, code, work) -> InterruptAt:
    """``work(trace)`` with a KeyboardInterrupt at the ``n``-th bytecode of ``code`` (it
    propagates); the trace, whose ``count`` tells how many bytecodes ran, if none came."""
    trace = InterruptAt(n, code)
    sys.settrace(trace)
    try:
        work(trace)
    finally:
        sys.settrace(None)
    return trace
