"""A SIGKILLed recorder, then recover_bag, then analyze_bag: at most one flush_period lost.

SIGKILL gives the recorder no chance to close its bag; what it made durable at its last
flush must be all that is recovered: at least what its last status before the kill reported
durable. The test also counts the samples it received itself, as a second subscriber of the
same publisher, up to the moment of the kill: the difference (what the recorder had not yet
received, written or flushed) is printed; delivery to the recorder trails delivery to the test
by what the load makes it (a full suite once: 761 samples), so it is not bounded here.
"""

from __future__ import annotations

from pathlib import Path
import signal
import subprocess

import pytest
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState

from recording_helpers import (GRAPH_TOPICS, graph_report, NS, reap, start_graph,
                               start_recorder, StatusProbe)
from edcc_ros.api.bags import read_bag
from edcc_ros.tools.recover_bag import recover

pytestmark = pytest.mark.system

FLUSH_PERIOD = 0.2   # [s]
RATE = 1000          # [Hz]


def kill_recorder(rec: subprocess.Popen[str], graph: subprocess.Popen[str]) -> None:
    """SIGKILL the recorder, no chance to close its bag; the graph then reports and ends."""
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10.0)
    graph_report(graph, 20.0)


@pytest.mark.timeout(90)
@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_sigkill_loses_at_most_one_flush_period(tmp_path: Path, storage: str) -> None:
    probe = StatusProbe()
    seen: list[int] = []
    durable: list[int] = []            # `durable` of each status, in order
    probe.node.create_subscription(
        DiagnosticArray, f'{NS}/recorder/status',
        lambda m: durable.extend(int(kv.value) for st in m.status for kv in st.values
                                 if kv.key == f'durable {GRAPH_TOPICS[0]}'), 10)
    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                     depth=1000)
    # The graph starts once this test and the recorder subscribe to each of its topics, so
    # both see every sample from the first.
    for topic in GRAPH_TOPICS:
        probe.node.create_subscription(
            JointState, topic, (lambda m: seen.append(1)) if topic == GRAPH_TOPICS[0]
            else (lambda m: None), qos)
    rec = start_recorder(tmp_path, 'killed', storage,
                         params=[f'flush_period:={FLUSH_PERIOD}'])
    graph = start_graph('--scenario', 'wall_800', '--method', 'tdpa', '--rate', str(RATE),
                        '--qos', 'reliable', '--loop', '--subscribers', '2')
    try:
        probe.wait(lambda: len(seen) >= 1500 and durable and durable[-1] > 0
                   and f'{NS}/synthetic_graph' in probe.values.get('parameters of', ''),
                   60.0, '1500 samples, some reported durable, with the parameter snapshot')
        received, reported = len(seen), durable[-1]
        kill_recorder(rec, graph)
    finally:
        reap()
        probe.close()
    assert not (tmp_path / 'killed' / 'metadata.yaml').exists()  # it really had no close
    counts = recover(tmp_path / 'killed', tmp_path / 'recovered')
    run = read_bag(tmp_path / 'recovered')
    print(f'{storage}: received {received} before the kill, {reported} reported durable, '
          f'{counts[GRAPH_TOPICS[0]]} recovered')
    assert counts[GRAPH_TOPICS[0]] >= run.record.steps
    assert counts[GRAPH_TOPICS[0]] >= reported
    assert run.method == 'tdpa' and run.scenario == 'wall_800'
    assert run.metrics()['steps'] == run.record.steps


@pytest.mark.timeout(90)
def test_what_was_written_a_flush_period_before_the_kill_is_all_recovered(
        tmp_path: Path) -> None:
    """The sharp form: once a status has reported every sample written and the next status
    (1 s later, five flush periods) still does, nothing may be missing. mcap keeps up to a
    chunk in memory between flushes, which the mid-run bound alone cannot tell from a flush."""
    steps = 1200
    probe = StatusProbe()
    reports: list[int] = []
    probe.node.create_subscription(
        DiagnosticArray, f'{NS}/recorder/status',
        lambda m: reports.extend(int(kv.value) for st in m.status for kv in st.values
                                 if kv.key == f'messages {GRAPH_TOPICS[0]}'), 10)
    rec = start_recorder(tmp_path, 'killed', 'mcap', params=[f'flush_period:={FLUSH_PERIOD}'])
    graph = start_graph('--scenario', 'wall_800', '--method', 'tdpa', '--steps', str(steps),
                        '--rate', str(RATE), '--qos', 'reliable', '--linger')
    try:
        probe.wait(lambda: reports[-2:] == [steps, steps]
                   and f'{NS}/synthetic_graph' in probe.values.get('parameters of', ''),
                   60.0, 'every sample written, reported twice')
        kill_recorder(rec, graph)
    finally:
        reap()
        probe.close()
    recover(tmp_path / 'killed', tmp_path / 'recovered')
    assert read_bag(tmp_path / 'recovered').record.steps == steps
