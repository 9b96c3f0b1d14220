"""Process set-up for real-time work, without ROS (the drive emulator runs without rclpy;
``stage_contract.ros`` re-exports it for the nodes)."""
from __future__ import annotations

import gc


def freeze_heap() -> None:
    """Call once before real-time work: every object alive now (modules, nodes, compiled
    kernels: ~140 000 in a graph process) is moved out of the garbage collector's reach.
    A full collection over them stops the process for 20-80 ms, two or three times in a
    10 s run (as many 1 kHz ticks missed); with them frozen it takes ~0.1 ms. Objects made
    later are collected as usual."""
    gc.collect()
    gc.freeze()
