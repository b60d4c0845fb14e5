"""device_driver as a process against the device emulator (a plant behind a pty), in real time.

The emulator runs in this process, so the test reads exactly what the device received; the
driver and the stand-in controller are their own processes, so SIGKILL and SIGINT are real.
"""

import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from edcc_ros.core.device.conversion import conversion_for
from edcc_ros.core.scenarios import get_scenario
from edcc_ros.nodes.common import DIAGNOSTICS_QOS, REALTIME_QOS
from edcc_ros.tools.device_emulator import DeviceEmulator
from graph_helpers import ROOT, RosClient

DT = 1e-3
TIMEOUT = 0.05          # command watchdog [s]


@pytest.fixture
def ros():
    client = RosClient('driver_test_client')
    yield client
    client.close()


@pytest.fixture
def emulator(tmp_path):
    sc = get_scenario('pendulum')
    emu = DeviceEmulator(sc.make_plant(), conversion_for(sc.resolution, sc.max_effort),
                         link=str(tmp_path / 'device'))
    emu.open_port()
    emu.start()
    yield emu
    emu.stop()


class Procs:
    """Child processes of one test, all killed at the end whatever happens."""

    def __init__(self, tmp_path):
        self.tmp = tmp_path
        self.procs = {}

    def start(self, name, args):
        log = open(self.tmp / f'{name}.log', 'wb')
        self.procs[name] = subprocess.Popen([sys.executable, *args], stdout=log,
                                            stderr=subprocess.STDOUT)
        return self.procs[name]

    def controller(self, name='controller', effort=0.5):
        return self.start(name, [str(ROOT / 'test' / 'stand_in_controller.py'), str(effort)])

    def driver(self, port, *params):
        args = [str(ROOT / 'scripts' / 'device_driver'), '--ros-args']
        for p in (f'port:={port}', f'command_timeout:={TIMEOUT}', 'auto_enable:=true',
                  'reconnect_period:=0.1') + params:
            args += ['-p', p]
        return self.start('driver', args)

    def log(self, name):
        return (self.tmp / f'{name}.log').read_text()

    def stop_all(self):
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    p.stop_all()


def wait_for(ros, predicate, timeout, what):
    """Spin the client until ``predicate`` holds (the emulator runs on its own thread)."""
    ros.spin_until(predicate, timeout, what)


def active(r):
    return r.enable and r.command != 0


class Diagnostics:
    def __init__(self, ros):
        self.last = {}
        ros.node.create_subscription(DiagnosticArray, 'device_driver/diagnostics',
                                     self._on, DIAGNOSTICS_QOS)

    def _on(self, msg):
        for st in msg.status:
            self.last = {kv.key: kv.value for kv in st.values}
            self.last['level'] = int.from_bytes(st.level, 'little') \
                if isinstance(st.level, bytes) else int(st.level)


def test_sigkill_of_the_controller_trips_the_watchdog_within_timeout_plus_one_sample(
        emulator, procs, ros):
    diag = Diagnostics(ros)
    procs.controller()
    driver = procs.driver(emulator.port)
    wait_for(ros, lambda: sum(map(active, emulator.commands())) > 500, 60, 'torque flowing')
    procs.procs['controller'].send_signal(signal.SIGKILL)
    procs.procs['controller'].wait()
    wait_for(ros, lambda: (lambda c: len(c) > 0 and not active(c[-1]))(emulator.commands()),
             5, 'zero torque')
    n_zero = len(emulator.commands())
    wait_for(ros, lambda: len(emulator.commands()) > n_zero + 300, 5, '0.3 s more commands')
    rec = emulator.commands()
    first_zero = next(i for i in range(len(rec)) if i > 0 and active(rec[i - 1])
                      and not active(rec[i]) and not any(map(active, rec[i:])))
    # Fresh commands all differ (the controller steps its effort); re-sent ones repeat it.
    fresh = max(i for i in range(1, first_zero) if rec[i].command != rec[i - 1].command)
    delay = rec[first_zero].time - rec[fresh].time
    ticks = rec[first_zero].tick - rec[fresh].tick
    print(f'last fresh command to first zero: {delay * 1e3:.2f} ms, {ticks} device samples')
    assert delay <= TIMEOUT + DT
    assert ticks <= round((TIMEOUT + DT) / DT)
    # Zero until reset: a new controller alone does not bring the torque back.
    wait_for(ros, lambda: diag.last.get('watchdog_trips') == '1', 5, 'trip in diagnostics')
    assert 'command watchdog' in diag.last['fault']
    heard = []
    ros.node.create_subscription(JointState, 'effort_command', heard.append, REALTIME_QOS)
    procs.controller('controller2')
    wait_for(ros, lambda: len(heard) > 100, 30, 'second controller running')
    n = len(emulator.commands())
    wait_for(ros, lambda: len(emulator.commands()) > n + 300, 5, 'commands meanwhile')
    assert not any(map(active, emulator.commands()[first_zero:]))
    reset = ros.node.create_client(Trigger, 'device_driver/reset')
    n_reset = len(emulator.commands())
    resp = ros.call(reset, Trigger.Request())
    assert resp.success and 'command watchdog' in resp.message
    wait_for(ros, lambda: any(map(active, emulator.commands()[n_reset:])), 10,
             'torque after reset')
    # Clean shutdown: exit 0, no traceback, and the last command the device got is zero.
    driver.send_signal(signal.SIGINT)
    assert driver.wait(timeout=10) == 0
    assert not active(emulator.commands()[-1])
    assert 'Traceback' not in procs.log('driver')


def test_unplugging_the_pty_reports_the_fault_and_reconnects_disabled(emulator, procs, ros):
    diag = Diagnostics(ros)
    procs.controller()
    driver = procs.driver(emulator.port)
    wait_for(ros, lambda: sum(map(active, emulator.commands())) > 300, 60, 'torque flowing')
    wait_for(ros, lambda: diag.last.get('link_state') == 'connected', 5, 'diagnostics')
    emulator.close_port()
    wait_for(ros, lambda: diag.last.get('link_state') == 'disconnected', 5, 'link fault')
    assert diag.last['level'] == 2 and int(diag.last['link_errors']) == 1
    assert diag.last['enabled'] == '0'
    emulator.open_port()                      # the port comes back under the same name
    wait_for(ros, lambda: diag.last.get('link_state') == 'connected', 10, 'reconnected')
    n = len(emulator.commands())
    wait_for(ros, lambda: len(emulator.commands()) > n + 300, 5, 'commands after reconnect')
    # The controller never stopped, yet nothing but zero reached the device.
    assert emulator.handshakes == 2
    assert not any(map(active, emulator.commands()[n:]))
    assert diag.last['enabled'] == '0' and diag.last['level'] == 1
    enable = ros.node.create_client(SetBool, 'device_driver/enable')
    n = len(emulator.commands())
    assert ros.call(enable, SetBool.Request(data=True)).success
    wait_for(ros, lambda: any(map(active, emulator.commands()[n:])), 10, 'torque again')
    driver.send_signal(signal.SIGINT)
    assert driver.wait(timeout=10) == 0
    log = procs.log('driver')
    assert 'link lost' in log and 'Traceback' not in log
    assert not active(emulator.commands()[-1])


def test_emergency_stop_and_rejected_parameters(emulator, procs, ros):
    procs.controller()
    driver = procs.driver(emulator.port)
    wait_for(ros, lambda: sum(map(active, emulator.commands())) > 100, 60, 'torque flowing')
    estop = ros.node.create_client(Trigger, 'device_driver/emergency_stop')
    assert ros.call(estop, Trigger.Request()).success
    n = len(emulator.commands())
    wait_for(ros, lambda: len(emulator.commands()) > n + 100, 5, 'commands after e-stop')
    rec = emulator.commands()
    # Commands written before the service answered may still arrive; then zero for good.
    stop = next(i for i in range(n - 5, len(rec)) if not active(rec[i]))
    assert stop < n + 3 and not any(map(active, rec[stop:]))
    enable = ros.node.create_client(SetBool, 'device_driver/enable')
    resp = ros.call(enable, SetBool.Request(data=True))
    assert not resp.success and 'emergency stop' in resp.message
    bad = ros.set_parameter('device_driver', 'max_effort', -1.0)
    assert not bad.successful
    bad = ros.set_parameter('device_driver', 'command_timeout', 1e-5)
    assert not bad.successful
    ok = ros.set_parameter('device_driver', 'max_effort', 1.0)
    assert ok.successful, ok.reason
    ro = ros.set_parameter('device_driver', 'port', '/dev/null')
    assert not ro.successful
    driver.send_signal(signal.SIGTERM)
    assert driver.wait(timeout=10) == 0
    assert 'Traceback' not in procs.log('driver')


def test_a_bad_parameter_stops_the_driver_with_a_reason(tmp_path, procs):
    p = procs.driver(str(tmp_path / 'nothing'), 'decoding:=3')
    assert p.wait(timeout=30) == 2
    log = procs.log('driver')
    assert 'decoding must be 1, 2 or 4' in log and 'Traceback' not in log
