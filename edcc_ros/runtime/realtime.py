"""SCHED_FIFO for the real-time loop, without ROS (the emulator uses it too).

On Linux a scheduling policy belongs to a thread, and a new thread inherits its creator's.
A process whose loop runs on a thread of its own, with the whole chain in the process
(``compose virtual_environment passivation device_driver``), puts only that thread under
SCHED_FIFO: the executor's thread (parameter services, timers, diagnostics) and the DDS
threads stay at normal priority, so a ``ros2 param set`` is answered whatever the loop does.
A process whose executor runs the loop's callbacks puts all its threads under it
(:func:`apply_process_priority`).
"""

from __future__ import annotations

import gc
import os
import sys

from edcc_ros.core.validation import ParameterError


def realtime_priority() -> int:
    """``EDCC_ROS_RT_PRIORITY``: SCHED_FIFO priority (1-99) of a loop process; 0 is off."""
    raw = os.environ.get('EDCC_ROS_RT_PRIORITY', '0')
    try:
        prio = int(raw)
    except ValueError:
        raise ParameterError(
            f'EDCC_ROS_RT_PRIORITY must be an integer 0-99, got {raw!r}') from None
    if not 0 <= prio <= 99:
        raise ParameterError(f'EDCC_ROS_RT_PRIORITY must be 0-99, got {prio}')
    return prio


def apply_realtime_priority(tid: int = 0) -> int:
    """Put the calling thread (or thread ``tid``) under SCHED_FIFO if ``EDCC_ROS_RT_PRIORITY``
    asks for it.

    Threads it creates afterwards inherit the policy. Needs root or an rtprio limit; without
    it the thread runs at normal priority and says so. :returns: the priority in force (0 if
    none).
    """
    prio = realtime_priority()
    if prio and hasattr(os, 'sched_setscheduler'):
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
        except OSError as exc:
            print(f'warning: SCHED_FIFO {prio} refused ({exc}); normal priority',
                  file=sys.stderr)
            return 0
    return prio


def apply_process_priority() -> int:
    """:func:`apply_realtime_priority` for every thread of this process (the executor, the DDS
    threads) and, by inheritance, the threads they create. :returns: the priority in force."""
    prio = apply_realtime_priority()
    if not prio:
        return 0
    try:
        tids = [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:
        return prio                 # not Linux: the calling thread only
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(prio))
        except OSError:
            pass                    # a thread that ended meanwhile
    return prio


def freeze_startup_objects() -> None:
    """Once a real-time loop starts: take everything start-up made (modules, nodes, buffers)
    out of the garbage collector's view (``gc.freeze``). A full collection otherwise scans
    them all: about 9 ms in a loop process, a sample's deadline missed several times over,
    while afterwards it scans only what the loop itself keeps. No swap here, so ``mlockall``
    would keep nothing more in memory than is already (docs/inprocess.md)."""
    gc.collect()
    gc.freeze()
