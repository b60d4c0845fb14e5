"""device_driver with N joints (``joint_names``) as a process against the 3-DOF emulator."""

import pytest
from sensor_msgs.msg import JointState

from edcc_ros.drivers.emulator import driver_parameters, nd_scenario_emulator
from edcc_ros.nodes.common import REALTIME_QOS
from graph_helpers import collector_frozen, RosClient
from test_device_driver import Diagnostics, procs  # noqa: F401 - the fixture

pytestmark = pytest.mark.system

NAMES = ['x', 'y', 'z']


@pytest.fixture
def ros():
    client = RosClient('driver_nd_test_client')
    yield client
    client.close()


@pytest.mark.timeout(90)
def test_three_joints_published_commanded_and_zeroed_together(tmp_path, procs, ros):  # noqa: F811
    emu = nd_scenario_emulator('wall_3d_slide', link=str(tmp_path / 'device'), hold=True,
                               watchdog_ms=200)
    emu.open_port()
    with collector_frozen():
        emu.start()
        try:
            params = driver_parameters(emu)
            assert params['joint_names'] == "['x','y','z']"
            extra = [f'{k}:={v}' for k, v in params.items() if k != 'port']
            # This test is the controller: the driver takes its commands, tagged with its name.
            procs.driver(emu.port, *extra, 'command_delay:=2',
                         'command_source:=driver_nd_test_client', timeout=0.1)
            states = []
            pub = ros.node.create_publisher(JointState, 'effort_command', REALTIME_QOS)
            out = JointState()
            out.header.frame_id = ros.node.get_fully_qualified_name()
            answering = [True]

            def on_state(msg):
                states.append((list(msg.name), list(msg.position), list(msg.effort)))
                if answering[0]:
                    out.header.stamp = msg.header.stamp
                    out.effort = [0.5, -0.25, 0.125]
                    pub.publish(out)
            ros.node.create_subscription(JointState, 'joint_states', on_state, REALTIME_QOS)
            diag = Diagnostics(ros)
            ros.spin_until(lambda: len(states) > 300, 30.0, '300 joint_states from the driver')
            assert all(names == NAMES and len(p) == len(e) == 3 for names, p, e in states)
            # The device applied the commands on every axis (to_wire of each over full scale).
            ros.spin_until(lambda: any(r.commands and all(r.commands) for r in emu.commands()),
                           10.0, 'a 3-axis command with all three nonzero')
            # Each published effort is what the device applied: the command (to the wire's
            # resolution) on every axis, or zero on every axis where a timed command came late.
            step = [c.full_scale_effort / 32767 for c in emu.conversions]
            command = [0.5, -0.25, 0.125]
            applied = [e for _, _, e in states[-100:]]
            hits = [all(abs(e[j] - command[j]) <= step[j] for j in range(3)) for e in applied]
            assert all(h or e == [0.0] * 3 for h, e in zip(hits, applied)), applied
            # Some acted (how many in time depends on the load; the others got zero, above).
            assert sum(hits) > 0
            # A command with one effort for three joints is dropped and counted.
            out1 = JointState()
            out1.header.frame_id = out.header.frame_id
            out1.header.stamp = ros.node.get_clock().now().to_msg()
            out1.effort = [1.0]
            pub.publish(out1)
            ros.spin_until(lambda: int(diag.last.get('rejected.effort_command.length', 0)) >= 1,
                           10.0, 'the malformed command counted in diagnostics')
            assert diag.last['joints'] == '3'
            assert 'protocol v3, 3 axes' in diag.last['link_message']
            # The controller stops: the command watchdog zeroes all three axes, disabled.
            answering[0] = False
            n = len(states)
            ros.spin_until(lambda: len(states) > n + 300, 30.0, 'samples after the stop')
            last = emu.commands()[-1]
            assert not last.enable and last.commands == (0, 0, 0)
            assert all(e == [0.0, 0.0, 0.0] for _, _, e in states[-20:])
            ros.spin_until(lambda: 'command watchdog' in diag.last.get('fault', ''), 10.0,
                           'the watchdog fault in diagnostics')
        finally:
            procs.stop_all()
            emu.stop()
