"""outputs.staged_folder: an interrupt at any bytecode of its set-up leaves nothing behind
(the sweep: support/interrupts.py)."""
import pytest

from xy_stage_analysis.outputs import staged_folder

from support.interrupts import interrupted_at

SET_UP = staged_folder.__wrapped__.__code__       # the generator's code, before its yield


def staged_under_trace(out, n: int):
    def work(trace):
        with staged_folder(out) as folder:
            trace.inside = True
            (folder / "result.txt").write_text("done")
    return interrupted_at(n, SET_UP, work)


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
