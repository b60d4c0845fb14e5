"""Processes and probes shared by the recorder and analyze_bag tests.

The recorder runs as its own process (as in an experiment); the graph is
``synthetic_graph.py``; the test process watches the recorder's ``~/status`` to know how
much it has written, so nothing waits on a fixed sleep.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from rosbags.rosbag2 import Reader

from edcc_ros.api.bags import deserialize, parameter_value

HERE = Path(__file__).resolve().parent
#: A namespace of this test run's own: a graph of another test run that happens to share the
#: domain (the domain id is pid-based) cannot add messages to these topics.
NS = f'/edcc_rec{os.getpid()}'
GRAPH_TOPICS = tuple(f'{NS}/{t}' for t in ('joint_states', 'environment/effort',
                                           'effort_command', 'passivation/state'))


_STARTED: list[subprocess.Popen[str]] = []


def reap() -> None:
    """SIGKILL every process these helpers started that still runs (teardown of a failed
    test), so no recorder or graph outlives its test."""
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10.0)


def _popen(args: list[str]) -> subprocess.Popen[str]:
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _STARTED.append(proc)
    return proc


def start_recorder(out: Path, name: str, storage: str = 'mcap', ns: str = NS,
                   params: Sequence[str] = ()) -> subprocess.Popen[str]:
    args = [sys.executable, '-m', 'edcc_ros.nodes.recorder', '--ros-args',
            '-p', f'output_dir:={out}', '-p', f'bag_name:={name}', '-p', f'storage:={storage}']
    if os.environ.get('RECORDER_DRAIN'):  # for measuring both ways
        args += ['-p', f'drain:={os.environ["RECORDER_DRAIN"]}']
    for p in params:
        args += ['-p', p]
    if ns:
        args += ['-r', f'__ns:={ns}']
    return _popen(args)


def start_graph(*args: str, ns: str = NS) -> subprocess.Popen[str]:
    cmd = [sys.executable, str(HERE / 'synthetic_graph.py'), *args]
    if ns:
        cmd += ['--ros-args', '-r', f'__ns:={ns}']
    return _popen(cmd)


def graph_report(proc: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    """Stop a graph (if still running) and return its ``{"published": ...}`` line."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err
    return dict(json.loads(out.strip().splitlines()[-1]))


def stop(proc: subprocess.Popen[str], sig: int = signal.SIGINT,
         timeout: float = 20.0) -> tuple[int, str]:
    """Signal a process and wait for it; (exit code, stderr)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s], from /proc/<pid>/stat."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class StatusProbe:
    """Follows a recorder's ``~/status`` in the test process."""

    def __init__(self, ns: str = NS) -> None:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('recorder_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.values: dict[str, str] = {}
        self.node.create_subscription(DiagnosticArray, f'{ns}/recorder/status',
                                      self._on_status, 10)

    def _on_status(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            self.values = {kv.key: kv.value for kv in st.values}

    def count(self, topic: str) -> int:
        return int(self.values.get(f'messages {topic}', 0))

    def wait(self, predicate: Callable[[], bool], timeout: float, what: str) -> None:
        """Spin until ``predicate()`` holds; fail after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f'timed out after {timeout} s waiting for {what}; '
                                     f'last status {self.values}')
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def bag_contents(path: Path) -> tuple[dict[str, list[int]], dict[str, dict[str, Any]],
                                      dict[str, Any]]:
    """(header stamps per topic, parameters per node folded from /parameter_events,
    {'message_count': from metadata.yaml, 'messages': read, 'connections': ...}) of a bag."""
    read = 0
    stamps: dict[str, list[int]] = {}
    params: dict[str, dict[str, Any]] = {}
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            read += 1
            msg = deserialize(raw, conn.msgtype)
            if conn.topic == '/parameter_events':
                node = params.setdefault(msg.node, {})
                for p in list(msg.new_parameters) + list(msg.changed_parameters):
                    node[p.name] = parameter_value(p.value)
            elif hasattr(msg, 'header'):
                stamps.setdefault(conn.topic, []).append(
                    msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        info = {'message_count': reader.message_count, 'messages': read,
                'connections': {c.topic: c for c in reader.connections}}
    return stamps, params, info
