"""What one sample of the in-process loop costs, back to back (a benchmark, not a test).

``sim_device``, ``virtual_environment`` and ``passivation`` in this process, on the in-process
transport (docs/inprocess.md), in real-time mode; the device's real-time thread is not
started: this tool calls, ``--samples`` times, what that thread does at each tick (step the
plant, publish the next joint state), so the figures are the chain's own cost without the
waits. Per sample it reports the whole call (the chain and, after the command, the DDS
copies) and the command latency as ``sim_device`` records it (from the joint state's stamp to
the command's arrival at the device). ``--readers`` starts another process with a reliable
KEEP_ALL raw reader on each of the four sample topics, as the recorder has, so that every
publish also makes its DDS copy.

Usage::

    bench_chain [--samples 5000] [--readers]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any, Sequence

TOPICS = ('joint_states', 'environment/effort', 'effort_command', 'passivation/state')

_READER = """
import sys, time
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
rclpy.init()
node = rclpy.create_node('bench_chain_reader')
qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                 history=HistoryPolicy.KEEP_ALL)
for topic in sys.argv[1:]:
    node.create_subscription(JointState, topic, lambda raw: None, qos, raw=True)
executor = SingleThreadedExecutor()
executor.add_node(node)
end = time.monotonic() + 120.0
while time.monotonic() < end and rclpy.ok():
    executor.spin_once(timeout_sec=0.1)
"""


def _quantiles(values_us: Any) -> dict[str, float]:
    import numpy as np
    return {'mean': float(np.mean(values_us)), 'p50': float(np.percentile(values_us, 50)),
            'p99': float(np.percentile(values_us, 99))}


def bench(samples: int, readers: bool) -> dict[str, Any]:
    import numpy as np
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.utilities import try_shutdown

    from edcc_ros.nodes.common import make_executor
    from edcc_ros.nodes.passivation import PassivationNode
    from edcc_ros.nodes.sim_device import SimDevice
    from edcc_ros.nodes.virtual_environment import VirtualEnvironment
    from edcc_ros.api.experiment import use_fastdds_profile

    from rclpy.signals import SignalHandlerOptions
    use_fastdds_profile()
    # Ctrl-C as KeyboardInterrupt (main), not as a context shut down under a running publish.
    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
    rt = [Parameter('mode', value='realtime')]
    dev = SimDevice(parameter_overrides=rt + [
        Parameter('scenario', value='prolonged'), Parameter('duration', value=0.0),
        Parameter('latency_samples', value=samples)])
    env = VirtualEnvironment(parameter_overrides=rt)
    pas = PassivationNode(parameter_overrides=rt)
    nodes = [dev, env, pas]
    executor = make_executor()
    for n in nodes:
        executor.add_node(n)
    reader = None
    try:
        if readers:
            reader = subprocess.Popen([sys.executable, '-c', _READER, *TOPICS])
            pubs = [dev._pub, env._pub, pas._cmd_pub, pas._state_pub]
            deadline = time.monotonic() + 30.0
            # Each publisher: its in-process receivers + the reader.
            while any(p.get_subscription_count() < n + 1
                      for p, n in zip(pubs, (2, 1, 1, 0))):
                if time.monotonic() > deadline:
                    raise TimeoutError('the reader process did not match within 30 s')
                time.sleep(0.05)
            time.sleep(0.5)
        dev.device.received = 1     # the loop is closed: the plant moves
        step, publish = dev._advance, dev._publish_sample
        warm = 500
        for _ in range(warm):
            step()
            publish()
        dev._latency_n = 0
        whole = np.zeros(samples)
        for i in range(samples):
            t0 = time.perf_counter_ns()
            step()
            publish()
            whole[i] = time.perf_counter_ns() - t0
        latency = dev._latency[:dev._latency_n] * 1e-3
        return {'samples': samples, 'readers': readers,
                'whole_us': _quantiles(whole * 1e-3),
                'to_command_us': _quantiles(latency),
                'answered': int(pas.pas.steps), 'load_1min': os.getloadavg()[0]}
    finally:
        if reader is not None:
            reader.kill()
            reader.wait()
        for n in nodes:
            n.destroy_node()
        try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='bench_chain', description=__doc__.splitlines()[0])
    ap.add_argument('--samples', type=int, default=5000, help='samples timed (default 5000)')
    ap.add_argument('--readers', action='store_true',
                    help='a reliable KEEP_ALL reader of the four topics in another process')
    args = ap.parse_args(argv)
    if args.samples < 1:
        ap.error(f'--samples must be at least 1, got {args.samples}')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    try:
        result = bench(args.samples, args.readers)
    except KeyboardInterrupt:
        print('bench_chain: interrupted; nothing measured', file=sys.stderr)
        return 130
    print(json.dumps(result, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
