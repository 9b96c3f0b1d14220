"""ROS domain ids: which ones Fast DDS can use, where a command takes its own from, and the
lock that keeps two runs off one domain. Only the Fast DDS check starts ROS (in a child)."""
import argparse
import os
import subprocess
import sys

import pytest

from xy_stage_bringup import ros_env
from xy_stage_bringup.ros_env import (DomainError, DomainInUse, check_domain_id, domain_id_arg,
                                      environment_domain_id, isolate, requested_domain)


@pytest.mark.parametrize("value, valid", [
    (-1, False), (0, True), (1, True), (101, True), (215, True), (232, True), (233, False),
    (300, False), ("7", True), (" 42 ", True), ("abc", False), ("", False), ("1.5", False),
])
def test_domain_ids_are_0_to_232(value, valid):
    if valid:
        assert check_domain_id(value) == int(value)
        assert domain_id_arg(str(value)) == int(value)
    else:
        with pytest.raises(DomainError):
            check_domain_id(value)
        with pytest.raises(argparse.ArgumentTypeError):
            domain_id_arg(str(value))


@pytest.mark.parametrize("domain, works", [(232, True), (233, False)])
def test_the_bound_is_where_fast_dds_stops(domain, works):
    """7400 + 250 x 232 = 65400 is a port; 7400 + 250 x 233 = 65650 is not."""
    code = ("import rclpy; rclpy.init(); n = rclpy.create_node('bound_check'); "
            "print('domain', n.context.get_domain_id()); n.destroy_node(); rclpy.shutdown()")
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    result = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                            text=True, timeout=60)
    if works:
        assert result.returncode == 0 and f"domain {domain}" in result.stdout, result.stderr
    else:
        assert result.returncode != 0
        assert "port number is too high" in result.stdout + result.stderr   # Fast DDS logs to stdout


def test_environment_domain_id(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert environment_domain_id() is None
    monkeypatch.setenv("ROS_DOMAIN_ID", "  ")
    assert environment_domain_id() is None             # rcl reads empty as unset too
    monkeypatch.setenv("ROS_DOMAIN_ID", "12")
    assert environment_domain_id() == 12
    for bad in ("-1", "233", "x"):
        monkeypatch.setenv("ROS_DOMAIN_ID", bad)
        with pytest.raises(DomainError, match="^ROS_DOMAIN_ID in the environment: "):
            environment_domain_id()


def test_requested_domain_prefers_the_option_then_the_environment(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "12")
    assert requested_domain(5) == (5, "--domain-id")
    assert requested_domain(None) == (12, "ROS_DOMAIN_ID of the environment")
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert requested_domain(None) == (None, "a free one on this host")
    with pytest.raises(DomainError):
        requested_domain(-1)


def test_isolate_refuses_a_bad_id_and_changes_nothing(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "12")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for bad in (-1, 233):
        with pytest.raises(DomainError):
            isolate(bad, "SUBNET")
    assert os.environ["ROS_DOMAIN_ID"] == "12"
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert isolate(7) == 7 and os.environ["ROS_DOMAIN_ID"] == "7"


def test_a_domain_in_use_is_held_by_one_holder_until_released():
    first = DomainInUse(231)
    assert first.held
    second = DomainInUse(231)
    assert not second.held                              # another run on this host: refused
    other_domain = DomainInUse(230)
    assert other_domain.held
    first.release()
    third = DomainInUse(231)
    assert third.held
    for d in (second, third, other_domain):
        d.release()


def test_a_domain_in_use_is_freed_when_its_holder_dies():
    code = ("import os, sys; from xy_stage_bringup.ros_env import DomainInUse; "
            "d = DomainInUse(231); print(d.held, flush=True); sys.stdin.read(); os._exit(0)")
    child = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "True"
        assert not DomainInUse(231).held
        child.kill()
        child.wait(timeout=10)
        here = DomainInUse(231)
        assert here.held
        here.release()
    finally:
        if child.poll() is None:
            child.kill()


def test_the_lock_is_not_inherited_by_children():
    held = DomainInUse(231)
    try:
        fd = held.fd
        assert not os.get_inheritable(fd)
    finally:
        held.release()
    assert ros_env.DOMAIN_ID_MAX == 232
