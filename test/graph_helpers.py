"""Helpers for tests that start the ROS graph as real processes."""

from __future__ import annotations

import contextlib
import gc
import json
import os
from pathlib import Path
import subprocess
import sys
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]


def run_experiment(out: Path, *args: str, timeout: float = 120.0) -> dict:
    """Run scripts/run_experiment as a subprocess; return its metrics entry."""
    cmd = [sys.executable, str(ROOT / 'scripts' / 'run_experiment'), '--out', str(out),
           '--quiet', *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stderr, proc.stderr
    doc = json.loads((out / 'metrics.json').read_text())
    (scenario, by_method), = doc['scenarios'].items()
    (_, metrics), = by_method.items()
    return metrics


class RosClient:
    """An rclpy context and node of the test's own, spun on demand with deadlines."""

    def __init__(self, name: str = 'test_client') -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float, what: str = 'condition') -> None:
        import time
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise TimeoutError(f'{what} not met within {timeout} s')
            self.executor.spin_once(timeout_sec=0.02)

    def call(self, client, request, timeout: float = 10.0):
        assert client.wait_for_service(timeout_sec=timeout), client.srv_name
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f'response of {client.srv_name}')
        return future.result()

    def set_parameter(self, node_name: str, name: str, value):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        client = self.node.create_client(SetParameters, f'/{node_name}/set_parameters')
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=value).to_parameter_msg()]
        return self.call(client, req).results[0]

    def get_parameter(self, node_name: str, name: str):
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        client = self.node.create_client(GetParameters, f'/{node_name}/get_parameters')
        req = GetParameters.Request()
        req.names = [name]
        return parameter_value_to_python(self.call(client, req).values[0])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()


def analyze_nd_bag(bag: Path, out: Path, scenario: str = 'wall_3d_slide') -> dict:
    """``scripts/analyze_bag BAG --out OUT`` on an N-DOF bag: it must exit 0, name the three
    joints and draw the three N-DOF figures. Returns the metrics.json it wrote."""
    proc = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'analyze_bag'), str(bag),
                           '--out', str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'joints x, y, z' in proc.stdout
    for fig in ('path', 'energy', 'passivation'):
        assert (out / f'{scenario}_{fig}.png').stat().st_size > 10_000
    return json.loads((out / 'metrics.json').read_text())


def start_node(module: str, log: Path, *params: str) -> subprocess.Popen:
    """Start a node module as its own process with ``-p name:=value`` parameters."""
    args = [sys.executable, '-m', module, '--ros-args']
    for p in params:
        args += ['-p', p]
    return subprocess.Popen(args, stdout=open(log, 'wb'), stderr=subprocess.STDOUT,
                            env=dict(os.environ))


def colcon_build(workspace: Path) -> Path:
    """``colcon build`` this package into ``workspace`` as a ROS install would; its prefix."""
    colcon = Path(sys.executable).parent / 'colcon'
    build = subprocess.run(
        [str(colcon), '--log-base', str(workspace / 'log'), 'build', '--paths', str(ROOT),
         '--build-base', str(workspace / 'build'), '--install-base',
         str(workspace / 'install')],
        capture_output=True, text=True, cwd=workspace, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    return workspace / 'install' / 'edcc_ros'


def install_site(prefix: Path) -> Path:
    """The site-packages of an installed prefix (what ``install/setup.bash`` puts first)."""
    return prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'


@contextlib.contextmanager
def collector_frozen() -> Iterator[None]:
    """Keep this process's garbage collector off a real-time peer it runs on a thread (the
    device emulator): a full collection of the suite's heap takes 70-90 ms in the pytest
    process here (gc callbacks, the first 30 test modules), beyond the driver's 0.1 s link
    timeout once the machine is loaded; the driver then reconnects disabled and no torque
    flows (seen in one CI run). Frozen, a collection scans only what the test allocates."""
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()
