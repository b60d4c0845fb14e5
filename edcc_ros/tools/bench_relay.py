"""The middleware's floor: the graph's hops, QoS, messages and executor, doing no work.

Three relay nodes with the topics of the real graph (docs/interfaces.md):

* ``dev``: publishes ``joint_states`` for sample k (lockstep), and sample k+1 when the
  ``effort_command`` stamped k arrives; re-sends an unanswered sample, as sim_device does;
* ``env``: answers each joint state on ``environment/effort`` with the same stamp;
* ``pas``: pairs joint state and environment effort by stamp and publishes
  ``effort_command`` and ``passivation/state`` (15 named values, as the real node does).

No plant, no environment law, no passivation: what is left is rclpy and DDS. Each role runs
as its own process (``python -m edcc_ros.tools.bench_relay ROLE``) through
:func:`edcc_ros.nodes.common.run`, so it spins on the same executor as the real nodes.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Any

from sensor_msgs.msg import JointState

from edcc_ros.analysis.records import STATE_FIELDS
from edcc_ros.nodes.common import GraphNode, LOCKSTEP_QOS, REALTIME_QOS, run, stamp_ns

ROLES = ('dev', 'env', 'pas')
#: The graph's lockstep QoS; ``EDCC_BENCH_QOS=best_effort`` measures the real-time one instead
#: (a lost sample then stalls the ring until the re-send).
QOS = REALTIME_QOS if os.environ.get('EDCC_BENCH_QOS') == 'best_effort' else LOCKSTEP_QOS


def _joint_state(n_pos: int, n_vel: int, n_eff: int, names: list[str]) -> JointState:
    msg = JointState()
    msg.name = names
    msg.position = [0.0] * n_pos
    msg.velocity = [0.0] * n_vel
    msg.effort = [0.0] * n_eff
    return msg


class RelayDevice(GraphNode):
    """Publishes sample k+1 as soon as the command for k arrives; ``steps`` samples in all."""

    def __init__(self, steps: int, observers: int = 1, **kwargs: Any) -> None:
        super().__init__('relay_device', **kwargs)
        self._steps = steps
        self._observers = observers
        self._pub = self.create_publisher(JointState, 'joint_states', QOS)
        self.create_subscription(JointState, 'effort_command', self._on_command, QOS)
        self._msg = _joint_state(1, 1, 1, ['joint'])
        self.k = 0
        self._waiting = -1
        self._last = 0.0
        self._started = False
        self._start_timer = self.create_timer(0.01, self._try_start)
        self.create_timer(0.05, self._resend)

    def _try_start(self) -> None:
        if (self._started or self._pub.get_subscription_count() < 2 + self._observers
                or self.count_publishers('effort_command') < 1):
            return
        self._started = True
        self._start_timer.cancel()
        self._publish()

    def _publish(self) -> None:
        ns = self.k * 1_000_000
        self._msg.header.stamp.sec, self._msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        self._waiting = ns
        self._pub.publish(self._msg)
        self._last = time.monotonic()

    def _resend(self) -> None:
        if self._started and not self.finished and time.monotonic() - self._last > 0.1:
            self._pub.publish(self._msg)
            self._last = time.monotonic()

    def _on_command(self, msg: JointState) -> None:
        if stamp_ns(msg.header.stamp) != self._waiting or self.finished:
            return
        self.k += 1
        if self.k >= self._steps:
            self.finished = True
            return
        self._publish()


class RelayEnvironment(GraphNode):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__('relay_environment', **kwargs)
        self._pub = self.create_publisher(JointState, 'environment/effort', QOS)
        self.create_subscription(JointState, 'joint_states', self._on_js, QOS)
        self._out = _joint_state(1, 0, 1, ['joint'])

    def _on_js(self, msg: JointState) -> None:
        self._out.header.stamp = msg.header.stamp
        self._pub.publish(self._out)


class RelayPassivation(GraphNode):
    """Named ``passivation`` so that its ``~/state`` is the topic the collector watches.

    Like the real node with ``wait_for_subscribers``, it answers only once ``~/state`` has its
    observer matched (the device re-sends meanwhile): the device waits for the collector on
    ``joint_states``, but that says nothing of ``passivation/state``, which matches on its own,
    and a short ring could otherwise finish before the collector sees it.
    """

    def __init__(self, observers: int = 1, **kwargs: Any) -> None:
        super().__init__('passivation', **kwargs)
        self._wait_for = observers
        self._cmd_pub = self.create_publisher(JointState, 'effort_command', QOS)
        self._state_pub = self.create_publisher(JointState, '~/state', QOS)
        self.create_subscription(JointState, 'joint_states', self._on_js, QOS)
        self.create_subscription(JointState, 'environment/effort', self._on_env, QOS)
        self._cmd = _joint_state(0, 0, 1, ['joint'])
        self._state = _joint_state(len(STATE_FIELDS), 0, 0, list(STATE_FIELDS))
        self._js: dict[int, JointState] = {}
        self._env: dict[int, JointState] = {}
        self._last = -1

    def _on_js(self, msg: JointState) -> None:
        self._arrive(msg, self._js, self._env)

    def _on_env(self, msg: JointState) -> None:
        self._arrive(msg, self._env, self._js)

    def _arrive(self, msg: JointState, mine: dict[int, JointState],
                other: dict[int, JointState]) -> None:
        if self._wait_for:
            if self._state_pub.get_subscription_count() < self._wait_for:
                return
            self._wait_for = 0
        ns = stamp_ns(msg.header.stamp)
        if ns == self._last:
            self._cmd_pub.publish(self._cmd)
            return
        if other.pop(ns, None) is None:
            mine[ns] = msg
            return
        self._last = ns
        mine.clear()
        other.clear()
        self._cmd.header.stamp = msg.header.stamp
        self._cmd_pub.publish(self._cmd)
        self._state.header.stamp = msg.header.stamp
        self._state_pub.publish(self._state)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in ROLES:
        print(f'usage: bench_relay {{{",".join(ROLES)}}} [STEPS]', file=sys.stderr)
        return 2
    role = argv[0]
    if role == 'dev':
        steps = int(argv[1]) if len(argv) > 1 else 1000
        return run([lambda: RelayDevice(steps)], [])
    return run([RelayEnvironment if role == 'env' else RelayPassivation], [])


if __name__ == '__main__':
    sys.exit(main())
