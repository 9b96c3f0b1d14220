"""outputs.staged_folder and files.write_bytes_atomic: an interrupt at any point of their
set-up leaves nothing behind.

A signal's KeyboardInterrupt can come between any two bytecodes; instead of sending
signals at random times (where they land differs from machine to machine), the sweep
raises one at every bytecode of the set-up in turn, with an opcode trace."""
import sys

import pytest

from xy_stage_analysis.outputs import staged_folder

SET_UP = staged_folder.__wrapped__.__code__       # the generator's code, before its yield


class InterruptAt:
    """A trace that raises KeyboardInterrupt at the ``n``-th bytecode run by ``code`` (the
    set-up of ``staged_folder`` unless told), until ``inside`` is set."""

    def __init__(self, n: int, code=SET_UP):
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


def staged_under_trace(out, n: int) -> InterruptAt:
    trace = InterruptAt(n)
    sys.settrace(trace)
    try:
        with staged_folder(out) as work:
            trace.inside = True
            (work / "result.txt").write_text("done")
    finally:
        sys.settrace(None)
    return trace


def test_an_interrupt_anywhere_in_the_set_up_leaves_nothing(tmp_path):
    n, interrupted = 0, 0
    while True:
        n += 1
        root = tmp_path / f"case-{n}"
        root.mkdir()
        out = root / "runs" / "day" / "x"            # two parent folders to make
        try:
            trace = staged_under_trace(out, n)
        except KeyboardInterrupt:
            interrupted += 1
            assert list(root.iterdir()) == [], n     # no parents, no .part, no x
            continue
        assert (out / "result.txt").read_text() == "done" and trace.count < n
        assert sorted(p.name for p in out.parent.iterdir()) == ["x"]
        break
    assert interrupted > 20          # the sweep went through the whole set-up


def test_into_an_existing_empty_folder_an_interrupt_leaves_it_empty(tmp_path):
    n = 0
    while True:
        n += 1
        out = tmp_path / f"mount-{n}"
        out.mkdir()
        try:
            staged_under_trace(out, n)
        except KeyboardInterrupt:
            assert list(out.iterdir()) == [], n
            continue
        assert [p.name for p in out.iterdir()] == ["result.txt"]
        break


def test_an_error_in_the_block_removes_what_it_wrote(tmp_path):
    out = tmp_path / "runs" / "x"
    with pytest.raises(RuntimeError):
        with staged_folder(out) as work:
            (work / "half.txt").write_text("half")
            raise RuntimeError("the work failed")
    assert list(tmp_path.iterdir()) == []


def test_an_interrupt_anywhere_in_an_atomic_write_leaves_the_old_file_or_the_new(tmp_path):
    """files.write_bytes_atomic: interrupted at any bytecode, the folder holds the old file
    or the new one (an interrupt after the rename), never a .part."""
    from xy_stage_analysis import files
    n = 0
    while True:
        n += 1
        folder = tmp_path / f"case-{n}"
        folder.mkdir()
        (folder / "summary.json").write_bytes(b"old")
        trace = InterruptAt(n, files.write_bytes_atomic.__code__)
        sys.settrace(trace)
        try:
            files.write_bytes_atomic(folder / "summary.json", b"new")
        except KeyboardInterrupt:
            assert [p.name for p in folder.iterdir()] == ["summary.json"], n
            assert (folder / "summary.json").read_bytes() in (b"old", b"new"), n
            continue
        finally:
            sys.settrace(None)
        assert (folder / "summary.json").read_bytes() == b"new" and trace.count < n
        assert [p.name for p in folder.iterdir()] == ["summary.json"]
        break
    assert n > 20
