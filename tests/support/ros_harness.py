"""A small in-process ROS harness for node tests: one context, one EventsExecutor."""
from __future__ import annotations

import time

import rclpy
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter


class Harness:
    def __init__(self):
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = EventsExecutor(context=self.context)
        self.nodes = []

    def add(self, node_class, overrides: dict | None = None, **kwargs):
        params = [Parameter(k, value=list(v) if isinstance(v, tuple) else v)
                  for k, v in (overrides or {}).items()]
        node = node_class(context=self.context, parameter_overrides=params, **kwargs)
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str):
        node = rclpy.create_node(name, context=self.context)
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def spin_until(self, predicate, timeout: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
            for node in self.nodes:
                if hasattr(node, "service"):
                    node.service()
            if predicate():
                return True
        return False

    def call(self, client, request, timeout: float = 10.0):
        assert self.spin_until(client.service_is_ready, timeout), f"{client.srv_name} not ready"
        future = client.call_async(request)
        assert self.spin_until(future.done, timeout), f"{client.srv_name} did not answer"
        return future.result()

    def close(self):
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)


def command_bytes(tick: int) -> bytes:
    """The CDR of an AxisCommand of ``tick`` (stamp t_k at 1 kHz, made-up current and force)."""
    from stage_contract import cdr
    return cdr.CommandEncoder().encode(tick * 1_000_000, tick, 0.25 * tick, 0.5 * tick)
