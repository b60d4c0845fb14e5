"""SCHED_FIFO for the processes of the real-time loop, without ROS (the emulator uses it too)."""

from __future__ import annotations

import gc
import os
import sys


def realtime_priority() -> int:
    """``EDCC_ROS_RT_PRIORITY``: SCHED_FIFO priority (1-99) of a loop process; 0 is off."""
    raw = os.environ.get('EDCC_ROS_RT_PRIORITY', '0')
    try:
        prio = int(raw)
    except ValueError:
        raise ValueError(f'EDCC_ROS_RT_PRIORITY must be an integer 0-99, got {raw!r}') from None
    if not 0 <= prio <= 99:
        raise ValueError(f'EDCC_ROS_RT_PRIORITY must be 0-99, got {prio}')
    return prio


def apply_realtime_priority() -> int:
    """Put this process under SCHED_FIFO if ``EDCC_ROS_RT_PRIORITY`` asks for it.

    Called before ``rclpy.init``, so every thread created afterwards (the device loop, the
    executor, the DDS receive threads) inherits the policy: a sample is not queued behind
    other processes' work. Needs root or an rtprio limit; without it the node runs at normal
    priority and says so. :returns: the priority in force (0 if none).
    """
    prio = realtime_priority()
    if prio and hasattr(os, 'sched_setscheduler'):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            print(f'warning: SCHED_FIFO {prio} refused ({exc}); normal priority',
                  file=sys.stderr)
            return 0
    return prio


def freeze_startup_objects() -> None:
    """Once a real-time loop starts: take everything start-up made (modules, nodes, buffers)
    out of the garbage collector's view (``gc.freeze``). A full collection otherwise scans
    them all: about 9 ms in a loop process, a sample's deadline missed several times over,
    while afterwards it scans only what the loop itself keeps. No swap here, so ``mlockall``
    would keep nothing more in memory than is already (docs/inprocess.md)."""
    gc.collect()
    gc.freeze()
