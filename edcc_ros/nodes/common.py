"""What every edcc_ros node shares: QoS, stamps, parameters, and a clean main loop."""

from __future__ import annotations

import gc
import math
import os
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)

# Re-exported: the nodes' run() and the tools use them from here.
from edcc_ros.realtime import (apply_process_priority, apply_realtime_priority,  # noqa: F401
                               realtime_priority)
from edcc_ros import transport
from edcc_ros.stopflag import StopFlag

MODES = ('lockstep', 'realtime')

#: Lockstep: nothing may be lost, the graph paces itself; depth covers slow observers.
LOCKSTEP_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=1000, durability=DurabilityPolicy.VOLATILE)
#: Real time: only the newest sample matters; a retransmitted old one would be late anyway.
REALTIME_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                          history=HistoryPolicy.KEEP_LAST, depth=1,
                          durability=DurabilityPolicy.VOLATILE)
#: Observers (collector, recorder) of a real-time stream: best effort like the publishers,
#: but a deep queue, so a burst is buffered rather than overwritten.
OBSERVER_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                          history=HistoryPolicy.KEEP_LAST, depth=1000,
                          durability=DurabilityPolicy.VOLATILE)
#: What a lockstep publisher offers: KEEP_ALL, so a reliable KEEP_ALL observer in another
#: process (the recorder) paces an in-process loop instead of losing samples.
LOCKSTEP_PUBLISHER_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                    history=HistoryPolicy.KEEP_ALL, depth=1000,
                                    durability=DurabilityPolicy.VOLATILE)
#: What a real-time publisher offers: reliable with 1 s of history at 4 kHz. The loop's
#: best-effort readers still get best effort (newest first, nothing retransmitted to them);
#: a reliable observer gets every sample unless it falls 4096 behind, and never blocks it.
REALTIME_PUBLISHER_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                    history=HistoryPolicy.KEEP_LAST, depth=4096,
                                    durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                             history=HistoryPolicy.KEEP_LAST, depth=10)


def sample_qos(mode: str) -> QoSProfile:
    """QoS of the per-sample streams for a timing mode (docs/interfaces.md)."""
    return LOCKSTEP_QOS if mode == 'lockstep' else REALTIME_QOS


def observer_qos(mode: str) -> QoSProfile:
    """QoS for a subscriber that must see every sample without slowing the loop."""
    return LOCKSTEP_QOS if mode == 'lockstep' else OBSERVER_QOS


#: How long a node being destroyed waits for reliable observers to acknowledge its samples
#: at the end of a run [s], over all its publishers.
ACK_TIMEOUT_S = 2.0
#: The same after SIGINT or SIGTERM [s]. A terminal or a supervisor signals the whole group,
#: so the recorder is closing at that moment too and a longer wait would only run out: the
#: process must be gone within 2 s of the signal, and the bag keeps what reached the recorder.
SIGNAL_ACK_TIMEOUT_S = 0.3

#: Executors a process may spin its nodes on; chosen per process with ``EDCC_ROS_EXECUTOR``.
EXECUTORS = ('single', 'events')
DEFAULT_EXECUTOR = 'events'


def executor_kind() -> str:
    """The executor of this process: ``EDCC_ROS_EXECUTOR`` if set, else the default."""
    kind = os.environ.get('EDCC_ROS_EXECUTOR', DEFAULT_EXECUTOR)
    if kind not in EXECUTORS:
        raise ValueError(f'EDCC_ROS_EXECUTOR must be one of {EXECUTORS}, got {kind!r}')
    return kind


def make_executor(kind: str | None = None) -> Any:
    """A new executor of ``kind`` (default :func:`executor_kind`).

    ``events`` is rclpy.experimental.EventsExecutor: its wait and dispatch run in C++, so a
    message costs less Python per callback (docs/performance.md has the figures).
    """
    kind = kind or executor_kind()
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp: Time, ns: int) -> None:
    stamp.sec, stamp.nanosec = divmod(ns, 1_000_000_000)


def copy_stamp(dst: Time, src: Time) -> None:
    """Copy a stamp by value. ``dst = src`` would make ``dst`` the same object as a field of
    the received message, which an in-process publisher changes in place at its next sample
    (docs/inprocess.md)."""
    dst.sec = src.sec
    dst.nanosec = src.nanosec


def names_joint(names: Sequence[str], joint: str) -> bool:
    """Whether a message's ``name`` field is exactly ``[joint]`` (no list built per sample)."""
    return len(names) == 1 and names[0] == joint


def finite_list(values: Sequence[float]) -> bool:
    # A loop, not all() over a generator: this runs several times per sample.
    isfinite = math.isfinite
    for v in values:
        if not isfinite(v):
            return False
    return True


class Throttle:
    """True at most once per ``period_s``, checked before a message is formatted or logged.

    rclpy's own ``throttle_duration_sec`` looks its caller up with ``inspect`` on every call,
    throttled or not: about 0.2 ms, tens of ms the first time, on the loop's thread when a
    node rejects samples in-process (the passivation rejected 2000 at the held start of an
    emulator run).
    """

    def __init__(self, period_s: float = 1.0) -> None:
        self.period_ns = int(period_s * 1e9)
        self._next_ns = 0

    def ready(self) -> bool:
        now = time.monotonic_ns()
        if now < self._next_ns:
            return False
        self._next_ns = now + self.period_ns
        return True


class ParameterHelper:
    """Declares parameters with descriptors and validates every change with a reason.

    ``validate(name, value, pending)`` raises ValueError with the reason to reject a value;
    ``pending`` maps every parameter name to the value it will have if the change is
    accepted, so cross-parameter rules can be checked. ``apply(changes)`` is called after a
    change passed validation; if it raises ValueError the change is rejected and nothing is
    set.
    """

    def __init__(self, node: Node, validate: Callable[[str, Any, dict[str, Any]], None],
                 apply: Callable[[dict[str, Any]], None]) -> None:
        self._node = node
        self._validate = validate
        self._apply = apply
        self.values: dict[str, Any] = {}

    def declare(self, name: str, default: Any, description: str, *, read_only: bool = False,
                low: float | None = None, high: float | None = None,
                choices: Iterable[str] = ()) -> Any:
        desc = ParameterDescriptor(description=description, read_only=read_only)
        options = tuple(choices)
        if options:
            desc.additional_constraints = 'one of: ' + ', '.join(options)
        if low is not None and high is not None:
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise TypeError(f'range on non-numeric parameter {name}')
            if isinstance(default, int):
                desc.integer_range = [IntegerRange(from_value=int(low), to_value=int(high))]
            else:
                desc.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                                to_value=float(high))]
        value = self._node.declare_parameter(name, default, desc).value
        self.values[name] = value
        return value

    def start(self) -> None:
        """Validate the initial values (from YAML or the command line), then watch changes."""
        for name, value in self.values.items():
            self._validate(name, value, self.values)
        self._node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        pending = dict(self.values)
        changes = {}
        for p in params:
            if p.name not in self.values:
                continue
            pending[p.name] = p.value
            changes[p.name] = p.value
        try:
            for name, value in changes.items():
                if type(value) is not type(self.values[name]):
                    raise ValueError(f'{name} must be of type {type(self.values[name]).__name__}')
                self._validate(name, value, pending)
            if changes:
                self._apply(changes)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values = pending
        return SetParametersResult(successful=True)


class GraphNode(Node):
    """Base of the edcc_ros nodes: ``finished`` ends the run, ``on_shutdown`` makes it safe.

    Its publishers and subscriptions go through the in-process transport
    (:mod:`edcc_ros.transport`, docs/inprocess.md): a message to a node of the same process is
    a direct call, and the node cannot tell.
    """

    finished = False

    def create_publisher(self, msg_type: Any, topic: str, qos_profile: QoSProfile | int,
                         **kwargs: Any) -> Any:
        # The sample streams: what a publisher offers so that observers can lose nothing.
        if qos_profile is LOCKSTEP_QOS:
            qos_profile = LOCKSTEP_PUBLISHER_QOS
        elif qos_profile is REALTIME_QOS:
            qos_profile = REALTIME_PUBLISHER_QOS
        kwargs.setdefault('publisher_class', transport.InProcessPublisher)
        pub = super().create_publisher(msg_type, topic, qos_profile, **kwargs)
        if isinstance(pub, transport.InProcessPublisher):
            transport.attach(self, pub, topic)
        return pub

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None],
                            qos_profile: QoSProfile | int, **kwargs: Any) -> Any:
        if kwargs.get('raw'):
            # Serialized messages come from DDS only (the recorder's way of taking them).
            return super().create_subscription(msg_type, topic, callback, qos_profile,
                                               **kwargs)
        if getattr(self, '_transport_timer', None) is None and transport.enabled():
            # Whether a topic fed in-process also has a publisher elsewhere (rarely changes).
            self._transport_timer = self.create_timer(0.5, lambda: transport.refresh(self))

        def make_dds(raw_callback: Callable[..., None] | None = None) -> Any:
            if raw_callback is None:
                return super(GraphNode, self).create_subscription(
                    msg_type, topic, callback, qos_profile, **kwargs)
            return super(GraphNode, self).create_subscription(
                msg_type, topic, raw_callback, qos_profile, raw=True, **kwargs)
        return transport.subscribe(self, msg_type, topic, callback, make_dds)

    def destroy_node(self) -> None:
        transport.detach(self)
        # A reliable observer (the recorder) may not have every sample yet: its publisher's
        # history has them until it acknowledges, so wait for that (bounded) before it goes.
        budget = SIGNAL_ACK_TIMEOUT_S if transport.interrupted() else ACK_TIMEOUT_S
        give_up = time.monotonic() + budget
        for pub in list(self.publishers):
            left = give_up - time.monotonic()
            if left <= 0.0:
                break
            if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                try:
                    pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
                except Exception:  # noqa: BLE001 - a context already shut down: nothing to wait
                    break
        super().destroy_node()

    def on_shutdown(self) -> None:
        """Called once before the node is destroyed (publish a last zero command, close files)."""

    def loop_runs_alone(self) -> bool:
        """Whether this node's 1 kHz loop runs on a thread of its own that needs nothing from
        the executor (a device whose commands come in-process, from its thread): then only
        that thread is real time, and it raises itself (:func:`run`)."""
        return False


def fed_in_process(subscription: Any) -> bool:
    """Whether a subscription of a :class:`GraphNode` gets its messages from an in-process
    publisher only (no DDS reader): its callback runs in the publishing thread."""
    return isinstance(subscription, transport.InProcessSubscription) and \
        subscription.dds is None


def spin_nodes(nodes: Sequence[GraphNode], stop: 'StopFlag | threading.Event',
               executor_kind: str | None = None) -> None:
    """Spin ``nodes`` on one executor until ``stop`` is set, a node finishes, or shutdown."""
    executor = make_executor(executor_kind)
    for n in nodes:
        executor.add_node(n)
    try:
        # A short timeout returns to Python regularly so a signal is seen promptly.
        while not stop.is_set() and rclpy.ok() and not any(n.finished for n in nodes):
            executor.spin_once(timeout_sec=0.05)
    finally:
        executor.shutdown(timeout_sec=0.5)


def run(factories: Sequence[Callable[[], GraphNode]], args: list[str] | None = None,
        executor_kind: str | None = None, loop_node: bool = True) -> int:
    """The ``main()`` of every executable: init, spin, and on SIGINT/SIGTERM or the end of the
    run call each node's ``on_shutdown`` *before* the context goes down (so a last zero
    command can still be published), then destroy and shut down. Exit code 0, no traceback.

    :param executor_kind: ``events`` or ``single``; default from ``EDCC_ROS_EXECUTOR``.
    :param loop_node: a node of the 1 kHz loop, which gets ``EDCC_ROS_RT_PRIORITY``;
        observers (the recorder) stay at normal priority. If a node's loop runs alone on its
        own thread (:meth:`GraphNode.loop_runs_alone`), only that thread is real time: the
        executor's thread, which serves the parameter services, and the DDS threads stay at
        normal priority. Otherwise the executor runs the loop, and every thread is.
    """
    try:
        prio = realtime_priority() if loop_node else 0
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    # rclpy's own handlers would shut the context down before we could publish zero torque.
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()

    def _handler(signum: int, frame: object) -> None:
        # Plain attribute writes only (edcc_ros/stopflag.py): a nested signal must not wait
        # on a lock its outer call holds.
        stop.set()
        transport.interrupt()
    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    nodes: list[GraphNode] = []
    code = 0
    try:
        for factory in factories:
            nodes.append(factory())
        # What exists now lives as long as the process: out of the collector's way, so that
        # a full collection (10 ms in a loop process, holding the GIL the loop's thread
        # needs) walks only what the run allocates. No collection first: it would stall a
        # device thread already running.
        gc.freeze()
        if prio and not any(n.loop_runs_alone() for n in nodes):
            apply_process_priority()
        spin_nodes(nodes, stop, executor_kind)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, InvalidParameterTypeException, InvalidParameterValueException) as exc:
        # A rejected parameter at start-up (by a node's check, or by rclpy against the
        # descriptor's range or type): say why, on one line, without a traceback.
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    finally:
        # Every node's on_shutdown before any is destroyed: a device thread may still be
        # delivering to its in-process peers until its own on_shutdown stops it.
        try:
            for n in nodes:
                n.on_shutdown()
        finally:
            for n in nodes:
                n.destroy_node()
            rclpy.try_shutdown()
            # Done and closed: a late second signal (ros2 launch forwards the terminal's
            # SIGINT) must not find Python's finalization, which puts SIG_DFL back, and end a
            # clean exit as 'killed by SIGINT'. Ignored signals stay ignored through it.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return code
