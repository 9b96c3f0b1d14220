"""A planner node fed by a test publisher standing in for the stage (the planner tests)."""
from sensor_msgs.msg import JointState

from contour_planner.planner_node import PlannerNode
from stage_contract import topics
from stage_contract.ros import SETPOINT_QOS, STATE_QOS
from stage_interfaces.msg import ContourSetpoint

from support.ros_harness import Harness

TS_NS = 1_000_000


def stream(h: Harness, overrides: dict, position, velocity=(0.0, 0.0), names=("x", "y")):
    """Start a planner, send it states from ``position`` (tick 0, then every 200 ticks) and
    return it and every setpoint it streamed, by tick (until the last, or nothing for 1 s)."""
    planner = h.add(PlannerNode, overrides)
    stage = h.node("fake_stage")
    pub = stage.create_publisher(JointState, topics.JOINT_STATES, STATE_QOS)
    got: dict[int, ContourSetpoint] = {}
    stage.create_subscription(ContourSetpoint, topics.SETPOINT,
                              lambda m: got.__setitem__(int(m.tick), m), SETPOINT_QOS)
    assert h.spin_until(lambda: pub.get_subscription_count() > 0
                        and planner.pub.get_subscription_count() > 0)
    tick = 0
    while True:
        msg = JointState(name=list(names), position=list(position), velocity=list(velocity))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(tick * TS_NS, 1_000_000_000)
        pub.publish(msg)
        done = h.spin_until(lambda: any(m.last for m in got.values())
                            or (tick + 200) in got, timeout=1.0)
        if not done or any(m.last for m in got.values()):
            return planner, got
        tick += 200
