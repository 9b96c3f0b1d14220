"""stage_interfaces: the generated messages import and round-trip through rclpy's CDR."""
import math

from rclpy.serialization import deserialize_message, serialize_message

from stage_interfaces.msg import AxisCommand, ContourSetpoint, ControllerState
from stage_interfaces.srv import StartContour


def test_setpoint_round_trips_through_cdr():
    msg = ContourSetpoint(tick=12345, x=0.0125, y=-0.003, vx=0.016, vy=-1e-9,
                          ax=0.0625, ay=math.pi, contour="four_leaf", last=True)
    msg.header.stamp.sec = 12
    msg.header.stamp.nanosec = 345000000
    back = deserialize_message(serialize_message(msg), ContourSetpoint)
    assert back == msg
    assert back.contour == "four_leaf" and back.last and back.tick == 12345


def test_command_and_state_round_trip():
    cmd = AxisCommand(tick=7, current=-1.25, force=-1.2)
    assert deserialize_message(serialize_message(cmd), AxisCommand) == cmd
    state = ControllerState(tick=7, axis="y", controller="afsmc", e=1e-6, s=-0.01,
                            g_hat=342.9, theta_p_norm=80.0, compute_time=4e-6)
    back = deserialize_message(serialize_message(state), ControllerState)
    assert back == state
    assert back.axis == "y" and back.g_hat == 342.9


def test_start_contour_service_types():
    request = StartContour.Request(contour="window", duration=5.0)
    assert deserialize_message(serialize_message(request), StartContour.Request) == request
    assert StartContour.Response(success=True).success
