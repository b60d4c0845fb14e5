"""Two roles of test_dds_profile.py: a reliable KEEP_ALL reader that is stopped (SIGSTOP)
while a writer sends a burst, then resumed; the writer says how long the reader then took to
have every message. Run as ``python dds_repair_probe.py writer COUNT`` (it starts the reader).
"""

import os
import select
import signal
import subprocess
import sys
import time

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_ALL,
                 depth=1000)
TOPIC = 'dds_repair_probe'


def reader(count: int) -> None:
    rclpy.init()
    node = rclpy.create_node('repair_reader')
    got: set[int] = set()
    node.create_subscription(Int64, TOPIC, lambda m: got.add(m.data), QOS)
    said_first = False
    while len(got - {-1}) < count:
        rclpy.spin_once(node, timeout_sec=0.05)
        if -1 in got and not said_first:
            print('first', flush=True)        # the writer may stop this process now
            said_first = True
    print('all', time.monotonic(), flush=True)


def writer(count: int) -> None:
    rclpy.init()
    node = rclpy.create_node('repair_writer')
    pub = node.create_publisher(Int64, TOPIC, QOS)
    proc = subprocess.Popen([sys.executable, __file__, 'reader', str(count)],
                            stdout=subprocess.PIPE, text=True)
    out = proc.stdout
    assert out is not None
    try:
        give_up = time.monotonic() + 30.0
        # Until the reader has a message: matched both ways, and its receive path is up.
        while not select.select([out], [], [], 0.05)[0]:
            assert time.monotonic() < give_up, 'the reader never got a message'
            pub.publish(Int64(data=-1))
        assert out.readline().strip() == 'first'
        os.kill(proc.pid, signal.SIGSTOP)
        for i in range(count):
            pub.publish(Int64(data=i))
        os.kill(proc.pid, signal.SIGCONT)
        resumed = time.monotonic()
        ready = select.select([out], [], [], 20.0)[0]
        assert ready, 'the reader did not get every message within 20 s'
        word, at = out.readline().split()
        assert word == 'all'
        print(f'{float(at) - resumed:.3f}', flush=True)
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
        proc.wait()


if __name__ == '__main__':
    {'reader': reader, 'writer': writer}[sys.argv[1]](int(sys.argv[2]))
