"""The node boilerplate of edcc_ros/nodes/common.py: sample intake, messages, limits."""

import math

from rclpy.logging import get_logger
from sensor_msgs.msg import JointState

from edcc_ros.nodes.common import (joint_message, SampleIntake, unlimited_if_zero,
                                   zero_if_unlimited)


def js(name=('j',), position=(0.1,), velocity=(0.0,), effort=(1.0,)):
    msg = JointState()
    msg.name, msg.position, msg.velocity, msg.effort = (list(name), list(position),
                                                        list(velocity), list(effort))
    return msg


def test_an_intake_takes_one_finite_value_per_field_of_its_joint():
    intake = SampleIntake(get_logger('test_intake'), 'joint state',
                          ('position', 'velocity', 'effort'), 'j')
    assert intake.accept(js())
    bad = [js(name=('k',)), js(name=()), js(name=('j', 'k')), js(position=()),
           js(velocity=(0.0, 0.0)), js(effort=(math.nan,)), js(position=(math.inf,)),
           js(velocity=(-math.inf,))]
    assert [intake.accept(m) for m in bad] == [False] * len(bad)
    assert intake.rejected == len(bad)
    assert not intake.check(js(effort=(math.nan,))) and intake.rejected == len(bad)


def test_an_intake_looks_only_at_its_fields_and_as_told_at_the_name():
    commands = SampleIntake(get_logger('test_intake'), 'effort_command', ('effort',), 'j',
                            unnamed_ok=True)
    assert commands.check(js(name=(), position=(), velocity=()))
    assert not commands.check(js(name=('k',)))
    anonymous = SampleIntake(get_logger('test_intake'), 'environment', ('position', 'effort'))
    assert anonymous.check(js(name=('anything',), velocity=(math.nan,)))
    assert not anonymous.check(js(effort=(1.0, 2.0)))


def test_a_message_is_allocated_with_its_fields_and_refilled_in_place():
    msg = joint_message(['a', 'b', 'c'], 'position')
    assert list(msg.name) == ['a', 'b', 'c'] and list(msg.position) == [0.0] * 3
    assert len(msg.velocity) == 0 and len(msg.effort) == 0
    position = msg.position
    position[2] = 4.0
    assert msg.position is position and msg.position[2] == 4.0


def test_zero_means_no_limit():
    assert unlimited_if_zero(0.0) == math.inf and unlimited_if_zero(2.5) == 2.5
    assert zero_if_unlimited(math.inf) == 0.0 and zero_if_unlimited(2.5) == 2.5
