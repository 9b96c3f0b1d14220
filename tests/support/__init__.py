"""Helpers the tests share: bags (bag_tools), full disks (disk_tools), an in-process ROS
harness (ros_harness). On the path through pytest.ini (``pythonpath = tests``)."""
