"""The xy-stage drive contract in code: names, QoS and parameter rules shared by every node.

``topics``  topic and service names, joint names, tick arithmetic (no ROS import)
``schema``  parameter-schema checks shared by the nodes and the preset loader (no ROS import)
``runtime`` process set-up for real-time work: the heap freeze (no ROS import)
``ros``     QoS profiles and parameter declaration from a schema (imports rclpy)
"""
