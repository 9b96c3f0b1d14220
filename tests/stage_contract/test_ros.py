"""The ROS side of the contract: the heap freeze before real-time work."""
import gc

from stage_contract.ros import freeze_heap


def test_freeze_heap_takes_the_objects_alive_now_out_of_the_collectors_reach():
    alive = [[i] for i in range(1000)]                  # tracked containers, alive now
    try:
        freeze_heap()
        assert gc.get_freeze_count() >= len(alive)
        tracked = {id(o) for o in gc.get_objects()}     # generations 0-2: what a collection scans
        assert id(alive) not in tracked and id(alive[0]) not in tracked
        later = [0]
        assert id(later) in {id(o) for o in gc.get_objects()}   # new objects: collected as usual
    finally:
        gc.unfreeze()                                   # the rest of the session as before


def test_a_node_that_refuses_its_parameters_says_so_in_one_line_and_exits_2():
    """spin_node: no traceback for a bad parameter (the bridge without expected_drive_id)."""
    import subprocess
    import sys
    done = subprocess.run([sys.executable, "-m", "xy_stage_drive.bridge_node"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert lines == ["bridge_node.py: refusing to start: expected_drive_id does not name the "
                     "drive this bridge may command"], done.stderr
