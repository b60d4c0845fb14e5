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
from edcc_ros.core.validation import ParameterError
from edcc_ros.nodes.common import (copy_stamp, GraphNode, joint_message, MODES, run,
                                   SampleIntake, sample_qos)


class VirtualEnvironment(GraphNode):
    """One node, one environment law, selectable and tunable at run time."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('virtual_environment', **kwargs)
        d = self._params.declare
        d('mode', 'lockstep', 'timing mode (selects QoS)', read_only=True, choices=MODES)
        d('joint_name', 'joint', 'joint to answer', read_only=True)
        d('environment', 'spring_damper', 'environment law', choices=tuple(REGISTRY))
        d('surface', 0.1, 'wall surface x* [m or rad]')
        for kind, cls in REGISTRY.items():
            for name, (default, desc) in cls.PARAMETERS.items():
                d(f'{kind}.{name}', float(default), desc)
        v = self._params.start()
        self.env = self._build(v)
        #: joint states the environment law answered with a non-finite force
        self.unanswerable = 0
        self.joint_name: str = v['joint_name']
        self._joint_in = SampleIntake(self.get_logger(), 'joint state', ('position', 'velocity'),
                                      self.joint_name)
        qos = sample_qos(v['mode'])
        self._pub = self.create_publisher(JointState, 'environment/effort', qos)
        self.create_subscription(JointState, 'joint_states', self._on_joint_state, qos)
        self._msg = joint_message([self.joint_name], 'position', 'effort')

    @property
    def dropped(self) -> int:
        """Joint states not answered: malformed, or the force they gave was not finite."""
        return self._joint_in.rejected + self.unanswerable

    @staticmethod
    def _build(values: dict[str, Any]) -> Any:
        kind = values['environment']
        params = {name: values[f'{kind}.{name}'] for name in REGISTRY[kind].PARAMETERS}
        return make_environment(kind, values['surface'], **params)

    def _validate(self, name: str, value: Any, pending: dict[str, Any]) -> None:
        if name == 'environment' and value not in REGISTRY:
            raise ParameterError(f'unknown environment {value!r}; expected one of '
                                 f'{", ".join(REGISTRY)}')
        if name == 'surface' or '.' in name:
            self._build(pending)  # raises ValueError naming the bad value

    def _apply(self, changes: dict[str, Any]) -> None:
        pending = dict(self._params.values)
        pending.update(changes)
        self.env = self._build(pending)

    def _on_joint_state(self, msg: JointState) -> None:
        if not self._joint_in.accept(msg):
            return
        env = self.env
        fc = env.force(msg.position[0], msg.velocity[0])
        if not math.isfinite(fc):
            self.unanswerable += 1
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
