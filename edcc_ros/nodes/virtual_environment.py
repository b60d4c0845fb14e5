"""``virtual_environment``: computes f_c for each joint state and publishes it, same stamp.

Publishes ``environment/effort`` (sensor_msgs/JointState): ``position = [x*]`` (the wall
surface, the controller's reference), ``effort = [-f_c]`` (the effort the environment asks
for, applied to the joint). Parameters ``environment`` (kind), ``surface`` and
``<kind>.<parameter>`` for every registered environment (edcc_ros/core/environments.py);
all may be changed at run time and take effect from the next sample.
"""

from __future__ import annotations

import math
from typing import Any

from sensor_msgs.msg import JointState

from edcc_ros.core.environments import make_environment, REGISTRY
from edcc_ros.nodes.common import (copy_stamp, finite_list, GraphNode, MODES, names_joint,
                                   ParameterHelper, run, sample_qos)


class VirtualEnvironment(GraphNode):
    """One node, one environment law, selectable and tunable at run time."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('virtual_environment', **kwargs)
        self._params = ParameterHelper(self, self._validate, self._apply)
        d = self._params.declare
        d('mode', 'lockstep', 'timing mode (selects QoS)', read_only=True, choices=MODES)
        d('joint_name', 'joint', 'joint to answer', read_only=True)
        d('environment', 'spring_damper', 'environment law', choices=tuple(REGISTRY))
        d('surface', 0.1, 'wall surface x* [m or rad]')
        for kind, cls in REGISTRY.items():
            for name, (default, desc) in cls.PARAMETERS.items():
                d(f'{kind}.{name}', float(default), desc)
        self._params.start()
        self.env = self._build(self._params.values)
        self.dropped = 0
        self.joint_name: str = self._params.values['joint_name']
        qos = sample_qos(self._params.values['mode'])
        self._pub = self.create_publisher(JointState, 'environment/effort', qos)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, qos)
        self._msg = JointState()
        self._msg.name = [self.joint_name]
        self._msg.position = [0.0]
        self._msg.effort = [0.0]

    @staticmethod
    def _build(values: dict[str, Any]) -> Any:
        kind = values['environment']
        params = {name: values[f'{kind}.{name}'] for name in REGISTRY[kind].PARAMETERS}
        return make_environment(kind, values['surface'], **params)

    def _validate(self, name: str, value: Any, pending: dict[str, Any]) -> None:
        if name == 'environment' and value not in REGISTRY:
            raise ValueError(f'unknown environment {value!r}; expected one of '
                             f'{", ".join(REGISTRY)}')
        if name == 'surface' or '.' in name:
            self._build(pending)  # raises ValueError naming the bad value

    def _apply(self, changes: dict[str, Any]) -> None:
        pending = dict(self._params.values)
        pending.update(changes)
        self.env = self._build(pending)

    def _on_joint_state(self, msg: JointState) -> None:
        if (len(msg.position) != 1 or len(msg.velocity) != 1
                or not finite_list(msg.position) or not finite_list(msg.velocity)
                or not names_joint(msg.name, self.joint_name)):
            self.dropped += 1
            self.get_logger().warn('dropping malformed joint state', throttle_duration_sec=1.0)
            return
        env = self.env
        fc = env.force(msg.position[0], msg.velocity[0])
        if not math.isfinite(fc):
            self.dropped += 1
            return
        out = self._msg
        copy_stamp(out.header.stamp, msg.header.stamp)
        out.position[0] = env.surface
        out.effort[0] = -fc
        self._pub.publish(out)


def main(args: list[str] | None = None) -> int:
    return run([VirtualEnvironment], args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
