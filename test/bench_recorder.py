#!/usr/bin/env python3
"""Benchmarks of the recorder (not tests): what SIGKILL loses, and best effort at 1 kHz.

    .venv/bin/python test/bench_recorder.py kill --storage mcap --seconds 5 --repeat 5
    .venv/bin/python test/bench_recorder.py qos --qos best_effort --seconds 30

``kill``: the synthetic graph publishes its four topics at 1 kHz (reliable); after
``--seconds`` (plus a random fraction of ``--flush-period``) the recorder gets SIGKILL and
the graph SIGTERM at once; the bag is rewritten with recover_bag and its joint_states count
compared with what was published.
``qos``: a 1 kHz run of ``--seconds``; messages missing from the bag per topic, and the
recorder's CPU use.
"""

from __future__ import annotations

import argparse
import os
import random
from pathlib import Path
import signal
import statistics
import sys
import tempfile
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 101))

from recording_helpers import (bag_contents, cpu_seconds, graph_report,  # noqa: E402
                               GRAPH_TOPICS, start_graph, start_recorder, StatusProbe, stop)
from edcc_ros.tools.recover_bag import recover  # noqa: E402


def kill_once(out: Path, storage: str, seconds: float, flush: float) -> tuple[int, int]:
    """(published, recovered) joint_states of one SIGKILLed recording."""
    probe = StatusProbe()
    rec = start_recorder(out, 'killed', storage, params=[f'flush_period:={flush}'])
    graph = start_graph('--scenario', 'prolonged', '--rate', '1000', '--qos', 'reliable',
                        '--loop')
    try:
        probe.wait(lambda: probe.count(GRAPH_TOPICS[0]) > 0, 60.0, 'the first sample')
        # A random phase against the flush timer: the status that started the clock is
        # published in step with it.
        # (The kill time is what is measured against, so here a sleep is the point.)
        time.sleep(seconds + random.uniform(0.0, flush))
        rec.send_signal(signal.SIGKILL)
        published = graph_report(graph, 20.0)['published']
    finally:
        stop(rec, signal.SIGKILL)
        probe.close()
    counts = recover(out / 'killed', out / 'recovered')
    return published, counts.get(GRAPH_TOPICS[0], 0)


def qos_run(out: Path, qos: str, seconds: float) -> None:
    steps = int(seconds * 1000)
    probe = StatusProbe()
    rec = start_recorder(out, 'qos', 'mcap')
    graph = start_graph('--scenario', 'prolonged', '--steps', str(steps), '--rate', '1000',
                        '--qos', qos, '--linger')
    try:
        probe.wait(lambda: probe.count(GRAPH_TOPICS[0]) > 0, 60.0, 'the first sample')
        c0, t0 = cpu_seconds(rec.pid), time.monotonic()
        probe.wait(lambda: graph.poll() is not None or _published(graph), seconds + 30.0,
                   'the graph')
        c1, t1 = cpu_seconds(rec.pid), time.monotonic()
        code, _ = stop(rec, signal.SIGINT)
    finally:
        stop(graph, signal.SIGTERM)
        stop(rec, signal.SIGKILL)
        probe.close()
    stamps, _, _ = bag_contents(out / 'qos')
    lost = {t: steps - len(set(stamps.get(t, []))) for t in GRAPH_TOPICS}
    print(f'{qos}: {steps} samples x 4 topics, missing per topic {lost}, recorder exit {code}, '
          f'CPU {100 * (c1 - c0) / (t1 - t0):.1f} % of one core')


def _published(graph: object) -> bool:
    import select
    out = getattr(graph, 'stdout')
    ready, _, _ = select.select([out], [], [], 0.0)
    return bool(ready)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('mode', choices=('kill', 'qos'))
    ap.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--flush-period', type=float, default=1.0)
    ap.add_argument('--repeat', type=int, default=1)
    ap.add_argument('--qos', choices=('reliable', 'best_effort'), default='best_effort')
    args = ap.parse_args()
    if args.mode == 'qos':
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                qos_run(Path(tmp), args.qos, args.seconds)
        return 0
    lost = []
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            published, recovered = kill_once(Path(tmp), args.storage, args.seconds,
                                             args.flush_period)
        lost.append(published - recovered)
        print(f'{args.storage}: published {published}, recovered {recovered}, lost '
              f'{published - recovered} samples (ms at 1 kHz)', flush=True)
    print(f'{args.storage}, flush_period {args.flush_period} s: lost median '
          f'{statistics.median(lost)}, max {max(lost)} ms of data over {args.repeat} kills')
    return 0


if __name__ == '__main__':
    sys.exit(main())
