"""files.write_bytes_atomic: an interrupt at any bytecode leaves the old file or the new one,
never a temporary (the sweep: support/interrupts.py)."""
from xy_stage_analysis import files

from support.interrupts import interrupted_at


def test_an_interrupt_anywhere_in_an_atomic_write_leaves_the_old_file_or_the_new(tmp_path):
    """files.write_bytes_atomic: interrupted at any bytecode, the folder holds the old file
    or the new one (an interrupt after the rename), never a .part."""
    n = 0
    while True:
        n += 1
        folder = tmp_path / f"case-{n}"
        folder.mkdir()
        (folder / "summary.json").write_bytes(b"old")
        try:
            trace = interrupted_at(n, files.write_bytes_atomic.__code__, lambda trace:
                                   files.write_bytes_atomic(folder / "summary.json", b"new"))
        except KeyboardInterrupt:
            assert [p.name for p in folder.iterdir()] == ["summary.json"], n
            assert (folder / "summary.json").read_bytes() in (b"old", b"new"), n
            continue
        assert (folder / "summary.json").read_bytes() == b"new" and trace.count < n
        assert [p.name for p in folder.iterdir()] == ["summary.json"]
        break
    assert n > 20
