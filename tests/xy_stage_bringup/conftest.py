"""Fixtures of the bringup tests."""
import pytest

from support.ros_harness import Harness


@pytest.fixture
def ros():
    """An in-process ROS harness (one context, one EventsExecutor), closed after the test."""
    harness = Harness()
    yield harness
    harness.close()
