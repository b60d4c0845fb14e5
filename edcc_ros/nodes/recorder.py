"""Records the graph's topics into rosbag2 bags with ``rosbags``, without deserializing.

``ros2 bag record`` does not come with the PyPI wheels, so this node writes bags that
``ros2 bag info/play``, Foxglove Studio and ``rosbags`` open (docs/recording.md):

- every topic is subscribed with ``raw=True``: the CDR bytes rclpy takes from the middleware
  are written as they are, stamped with the middleware's reception time;
- a topic is subscribed once a publisher of it is seen (its type and offered QoS come from the
  graph), with a deep history so a slow moment of the recorder does not drop messages; the
  offered QoS of its publishers goes into the bag's connection metadata for ``ros2 bag play``;
- ``/parameter_events`` is always recorded, and every node found on the graph is asked for its
  parameters once (``list_parameters``/``get_parameters``): the answer is written to
  ``/parameter_events`` as one ``rcl_interfaces/msg/ParameterEvent`` whose
  ``new_parameters`` hold all of that node's parameters. So the bag alone says which method,
  variant, environment and gains produced it, and every later change follows as recorded;
- with ``max_bag_size`` or ``max_bag_duration`` the recording is split into parts, each
  starting with the parameters of every node known so far; a split waits until every node
  that publishes a recorded topic has answered its parameter query (or ``parameter_timeout``
  gave up on it), so every part that holds a node's samples also names its parameters;
- every ``flush_period`` the pending data is made durable (mcap: the open chunk is closed and
  the file flushed; sqlite3: the transaction is committed), which bounds what a SIGKILL loses;
- on SIGINT, SIGTERM or the end of ``duration`` the bag is closed with its index and
  ``metadata.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import importlib
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, Callable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future
from rcl_interfaces.msg import ParameterEvent
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, ListParameters
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from edcc_ros.runtime.bagwrite import FastWriter
from edcc_ros.core.validation import ParameterError
from edcc_ros.nodes.common import diagnostics, GraphNode, run

from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness
from rosbags.interfaces import QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores

#: What the graph publishes (docs/interfaces.md); relative names follow the recorder's namespace.
DEFAULT_TOPICS = ['joint_states', 'environment/effort', 'effort_command', 'passivation/state',
                  'sim_device/timing', 'device_driver/diagnostics', 'passivation/diagnostics',
                  'virtual_environment/diagnostics', '/parameter_events']
PARAMETER_EVENTS = '/parameter_events'
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
RELIABILITY = ('auto', 'reliable', 'best_effort')
#: Messages taken per subscription in one drain: bounds the work of one callback.
DRAIN_LIMIT = 64
#: The profile every rclpy/rclcpp node publishes /parameter_events with.
PARAMETER_EVENTS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                  history=HistoryPolicy.KEEP_LAST, depth=1000,
                                  durability=DurabilityPolicy.VOLATILE)


def _qos_time(d: Any) -> QosTime:
    sec, nsec = divmod(int(d.nanoseconds), 1_000_000_000)
    return QosTime(sec, nsec)


def to_bag_qos(q: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbags writes it into the connection metadata.

    rclpy's policy enums and rosbags' share their integer values (both mirror rmw's).
    """
    return Qos(history=QosHistory(int(q.history)), depth=int(q.depth),
               reliability=QosReliability(int(q.reliability)),
               durability=QosDurability(int(q.durability)), deadline=_qos_time(q.deadline),
               lifespan=_qos_time(q.lifespan), liveliness=QosLiveliness(int(q.liveliness)),
               liveliness_lease_duration=_qos_time(q.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def message_class(msgtype: str) -> Any:
    """The Python class of ``pkg/msg/Type`` (rosidl_runtime_py is not on PyPI)."""
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def parameter_event(node: str, params: list[ParameterMsg], stamp_ns: int) -> ParameterEvent:
    """A ParameterEvent that declares ``params`` of ``node``: how a snapshot is recorded."""
    ev = ParameterEvent(node=node, new_parameters=params)
    ev.stamp.sec, ev.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return ev


@dataclass
class _Topic:
    """One recorded topic: its subscription and its connection in the current bag file."""

    name: str
    msgtype: str = ''
    qos: list[Qos] = field(default_factory=list)
    conn: Connection | None = None
    count: int = 0
    #: messages made durable by the last flush (what a SIGKILL now cannot lose)
    durable: int = 0
    subscribed: bool = False


@dataclass
class _Snapshot:
    """Progress of the parameter query of one node."""

    name: str
    deadline: float
    list_client: Any = None
    get_client: Any = None
    pending: bool = False
    done: bool = False
    failed: bool = False
    #: When the pending query was sent [s, monotonic], and which attempt it is: an answer to
    #: an abandoned attempt is ignored.
    sent_at: float = 0.0
    attempt: int = 0


#: A parameter query unanswered for this long is sent again [s]. A request sent just as the
#: service's reply writer is being matched can be lost (ros2/rmw_fastrtps#704), and its future
#: then never completes; without a retry that node's parameters would be missing from the bag.
QUERY_RETRY_S = 1.0


class Recorder(GraphNode):
    """Writes the configured topics into a rosbag2 bag (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', **kwargs)
        self._declare()
        p = self._params.start()
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        root = Path(p['output_dir'])
        name = p['bag_name'] or time.strftime('edcc_%Y%m%d_%H%M%S')
        #: The bag, or with splitting the directory that holds the bags ``<name>_<i>``.
        self.path = root / name
        if self.path.exists():
            raise ParameterError(f'output {self.path} exists already; choose another bag_name')
        self._split = p['max_bag_size'] > 0 or p['max_bag_duration'] > 0.0
        self._index = 0
        self._writer: Writer | None = None
        #: the writer's messages with fewer Python calls (edcc_ros/runtime/bagwrite.py)
        self._fast: FastWriter | None = None
        self._opened = 0.0
        self.closed = False
        self.finished = False
        self._t0 = time.monotonic()
        self._topics: dict[str, _Topic] = {}
        for t in p['topics']:
            full = self.resolve_topic_name(t)
            self._topics.setdefault(full, _Topic(full))
        # Parameters are the point of a bag: /parameter_events is always recorded.
        self._topics.setdefault(PARAMETER_EVENTS, _Topic(PARAMETER_EVENTS))
        self._snapshots: dict[str, _Snapshot] = {}
        #: The latest parameters of every node seen, so each split starts with all of them.
        self._known: dict[str, dict[str, ParameterMsg]] = {}
        self._raw: list[tuple[_Topic, Any]] = []
        self._open_bag()
        self._snapshot_self()
        self._status_pub = self.create_publisher(DiagnosticArray, '~/status', 10)
        self._discover()
        self.create_timer(p['discovery_period'], self._discover)
        self.create_timer(p['flush_period'], self._flush)
        self.create_timer(1.0, self._publish_status)
        self.get_logger().info(f'recording {len(self._topics)} topics into {self.path} '
                               f'({p["storage"]})')

    # -- parameters ----------------------------------------------------------------------

    def _declare(self) -> None:
        d = self._params.declare
        d('topics', DEFAULT_TOPICS, "topics to record; relative names follow this node's "
          'namespace; /parameter_events is always added', read_only=True)
        d('storage', 'mcap', 'storage plugin', read_only=True, choices=STORAGES)
        d('output_dir', 'bags', 'directory in which the bag directory is created',
          read_only=True)
        d('bag_name', '', 'name of the bag directory (must not exist); empty: '
          'edcc_YYYYmmdd_HHMMSS', read_only=True)
        d('bag_version', 9, 'rosbag2 metadata version (8 or 9)', read_only=True, low=8, high=9)
        d('max_bag_size', 0, 'split when the bag file exceeds this size [bytes], checked '
          'every flush_period, once every publisher has its parameters in the bag; 0: no split',
          read_only=True, low=0, high=2**62)
        d('max_bag_duration', 0.0, 'split after this long [s], checked every flush_period, '
          'once every publisher has its parameters in the bag; 0: no split',
          read_only=True, low=0.0, high=1e9)
        d('flush_period', 1.0, 'make recorded data durable this often [s]: bounds what a '
          'SIGKILL loses', read_only=True, low=0.01, high=3600.0)
        d('reliability', 'auto', 'subscription reliability: auto (reliable if every '
          'publisher offers reliable, else best effort), reliable or best_effort',
          read_only=True, choices=RELIABILITY)
        d('queue_depth', 1000, 'history depth of each subscription [messages]', read_only=True,
          low=1, high=100000)
        d('discovery_period', 0.1, 'how often new topics and nodes are looked for [s]',
          read_only=True, low=0.01, high=60.0)
        d('parameter_timeout', 10.0, "how long a new node's parameter services are waited "
          'for [s]', read_only=True, low=0.0, high=3600.0)
        d('drain', True, 'in each message callback, also take what has arrived on the '
          'other topics (fewer executor wake-ups: less CPU)', read_only=True)
        d('duration', 0.0, 'stop and close the bag after this long [s]; 0: until SIGINT '
          'or SIGTERM', read_only=True, low=0.0, high=1e9)

    def _validate(self, name: str, value: Any, pending: dict[str, Any]) -> None:
        # Every parameter is read-only (rclpy refuses changes before this runs): these rules
        # judge the start-up values, and one made writable later.
        if name == 'storage' and value not in STORAGES:
            raise ParameterError(f'storage must be one of {", ".join(STORAGES)}, got {value!r}')
        if name == 'reliability' and value not in RELIABILITY:
            raise ParameterError(f'reliability must be one of {", ".join(RELIABILITY)}, '
                                 f'got {value!r}')
        if name == 'bag_version' and value not in (8, 9):
            raise ParameterError(f'bag_version must be 8 or 9, got {value!r}')
        if name == 'topics' and (not value or any(not t for t in value)):
            raise ParameterError('topics must be a non-empty list of topic names')
        if name == 'output_dir' and not value:
            raise ParameterError('output_dir must not be empty')
        if name in ('max_bag_size', 'max_bag_duration', 'duration', 'parameter_timeout') \
                and not (value >= 0 and math.isfinite(value)):
            raise ParameterError(f'{name} must be finite and >= 0, got {value!r}')
        if name in ('flush_period', 'discovery_period', 'queue_depth') and not value > 0:
            raise ParameterError(f'{name} must be > 0, got {value!r}')

    # -- bag files -----------------------------------------------------------------------

    def _bag_path(self) -> Path:
        return self.path / f'{self.path.name}_{self._index}' if self._split else self.path

    def _open_bag(self) -> None:
        path = self._bag_path()
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = Writer(path, version=self._params.values['bag_version'],
                        storage_plugin=STORAGES[self._params.values['storage']])
        writer.open()
        self._writer = writer
        self._fast = FastWriter(writer)
        self._opened = time.monotonic()
        for topic in self._topics.values():
            topic.conn = None
            if topic.msgtype:
                self._connect(topic)
        if PARAMETER_EVENTS in self._topics and not self._topics[PARAMETER_EVENTS].msgtype:
            pe = self._topics[PARAMETER_EVENTS]
            pe.msgtype = 'rcl_interfaces/msg/ParameterEvent'
            pe.qos = [to_bag_qos(PARAMETER_EVENTS_QOS)]
            self._connect(pe)

    def _snapshot_self(self) -> None:
        """This node's own parameters: where the recording settings are seen in the bag."""
        params = [p.to_parameter_msg() for p in self._parameters.values()]
        self._write_parameters(self.get_fully_qualified_name(), params, time.time_ns())

    def _connect(self, topic: _Topic) -> None:
        assert self._writer is not None
        topic.conn = self._writer.add_connection(
            topic.name, topic.msgtype, typestore=self._typestore, serialization_format='cdr',
            offered_qos_profiles=topic.qos)

    def _flush(self) -> None:
        """Make what was written durable; split if a limit is reached. Runs on a timer."""
        writer = self._writer
        if writer is None or writer.storage is None:
            return
        storage: Any = writer.storage
        # rosbags buffers an mcap chunk of up to 1 MiB and keeps sqlite3's transaction open
        # until close; both would be lost on SIGKILL. These are its storage objects' own
        # members (rosbags 0.11): close_chunk() is what close() calls.
        if hasattr(storage, 'close_chunk'):
            if any(storage.chunk.msgs.values()):
                storage.close_chunk()
            storage.bio.flush()
        elif hasattr(storage, 'conn'):
            storage.conn.commit()
        for t in self._topics.values():
            t.durable = t.count
        p = self._params.values
        if self._split and not self._sources_unanswered():
            size = os.path.getsize(storage.path)
            if (p['max_bag_size'] and size >= p['max_bag_size']) or (
                    p['max_bag_duration'] and
                    time.monotonic() - self._opened >= p['max_bag_duration']):
                writer.close()
                self._index += 1
                self._open_bag()
                # Each bag says on its own which parameters produced it.
                self._snapshot_self()
                stamp = time.time_ns()
                for node, known in self._known.items():
                    self._write_parameters(node, list(known.values()), stamp)

    def _sources_unanswered(self) -> bool:
        """Whether a node that publishes a recorded topic has not yet answered its parameter
        query (nor been given up on): the open part may hold its samples, and its answer is
        written into the open part, so a split waits for it. Other nodes (a tool that only
        listens) do not hold a split back."""
        for topic in self._topics.values():
            if topic.name == PARAMETER_EVENTS:  # every node publishes it
                continue
            for info in self.get_publishers_info_by_topic(topic.name):
                fqn = info.node_namespace.rstrip('/') + '/' + info.node_name
                snap = self._snapshots.get(fqn)
                if snap is None or not (snap.done or snap.failed):
                    return True
        return False

    def on_shutdown(self) -> None:
        self.close()
        print(f'recorder: closed {self.path}: ' + ', '.join(
            f'{k} {v}' for k, v in self.counts.items()), file=sys.stderr)

    def close(self) -> None:
        """Stop recording and close the bag (index and metadata.yaml written). Idempotent."""
        if self.closed:
            return
        self.closed = True
        if self._fast is not None:
            # What had reached this process when the run ended belongs in the bag too (a
            # KEEP_ALL reader may hold more than queue_depth).
            self._drain(self._fast, 1 << 30)
        self._raw.clear()
        for sub in list(self.subscriptions):
            self.destroy_subscription(sub)
        if self._writer is not None:
            self._writer.close()
            self._writer = None
            self._fast = None

    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded per topic since start (all splits)."""
        return {t.name: t.count for t in self._topics.values()}

    # -- subscriptions -------------------------------------------------------------------

    def _callback(self, topic: _Topic) -> Callable[[bytes, dict[str, Any]], None]:
        if topic.name == PARAMETER_EVENTS:
            return self._on_parameter_event

        drain = self._params.values['drain']  # read-only

        # The hot path: no logging, no allocation beyond what rclpy and rosbags need.
        def on_message(raw: bytes, info: dict[str, Any]) -> None:
            fast = self._fast
            if fast is not None and topic.conn is not None:
                fast.write(topic.conn, info['received_timestamp'], raw)
                topic.count += 1
                if drain:
                    self._drain(fast)
        return on_message

    def _drain(self, fast: FastWriter, limit: int = DRAIN_LIMIT) -> None:
        """Take what else has arrived on every raw subscription, up to ``limit`` each.

        The executor's cost is per wake-up (it rebuilds its wait set in Python), not per
        message; the graph publishes its four topics within microseconds, so one wake-up can
        write them all. A subscription drained here is simply found empty by the executor.
        """
        write = fast.write
        for topic, sub in self._raw:
            conn = topic.conn
            if conn is None:
                continue
            handle = sub.handle
            take, msg_type = handle.take_message, sub.msg_type
            n = 0
            with handle:
                while n < limit:
                    got = take(msg_type, True)
                    if got is None:
                        break
                    write(conn, got[1]['received_timestamp'], got[0])
                    n += 1
            topic.count += n

    def _on_parameter_event(self, raw: bytes, info: dict[str, Any]) -> None:
        # Rare (a change, a new node): worth deserializing to keep the parameters known.
        topic = self._topics[PARAMETER_EVENTS]
        if self._writer is None or topic.conn is None:
            return
        self._writer.write(topic.conn, info['received_timestamp'], raw)
        topic.count += 1
        ev = deserialize_message(raw, ParameterEvent)
        known = self._known.setdefault(ev.node, {})
        for prm in list(ev.new_parameters) + list(ev.changed_parameters):
            known[prm.name] = prm
        for prm in ev.deleted_parameters:
            known.pop(prm.name, None)

    def _write_parameters(self, node: str, params: list[ParameterMsg], stamp: int) -> None:
        pe = self._topics[PARAMETER_EVENTS]
        if self._writer is None or pe.conn is None:
            return
        self._writer.write(pe.conn, stamp, serialize_message(
            parameter_event(node, params, stamp)))
        pe.count += 1

    def _discover(self) -> None:
        """Subscribe to configured topics that got publishers; query new nodes' parameters."""
        if self.closed:
            return
        duration = self._params.values['duration']
        if duration and time.monotonic() - self._t0 >= duration:
            self.finished = True
        for topic in self._topics.values():
            if not topic.subscribed:
                self._try_subscribe(topic)
        now = time.monotonic()
        me = self.get_fully_qualified_name()
        for name, ns in self.get_node_names_and_namespaces():
            fqn = ns.rstrip('/') + '/' + name
            if fqn != me and fqn not in self._snapshots:
                self._snapshots[fqn] = _Snapshot(
                    fqn, now + self._params.values['parameter_timeout'])
        for snap in self._snapshots.values():
            if snap.pending and now - snap.sent_at > QUERY_RETRY_S:
                snap.pending = False
            if snap.done or snap.pending or snap.failed:
                continue
            if now <= snap.deadline:
                self._query(snap)
            elif snap.list_client is not None:  # no parameter services: give up on it
                self.destroy_client(snap.list_client)
                self.destroy_client(snap.get_client)
                snap.list_client = snap.get_client = None
                snap.failed = True

    def _try_subscribe(self, topic: _Topic) -> None:
        infos = self.get_publishers_info_by_topic(topic.name)
        if not infos and topic.name != PARAMETER_EVENTS:
            return
        if infos:
            msgtype = infos[0].topic_type
            if any(i.topic_type != msgtype for i in infos):
                return  # mixed types on one topic: wait until it is unambiguous
            try:
                self._typestore.generate_msgdef(msgtype, ros_version=2)
                cls = message_class(msgtype)
            except Exception as exc:  # noqa: BLE001 - unknown type: say so once, skip it
                self.get_logger().error(f'cannot record {topic.name} ({msgtype}): {exc}')
                topic.subscribed = True
                return
            offered = [i.qos_profile for i in infos]
        else:
            msgtype, cls, offered = ('rcl_interfaces/msg/ParameterEvent', ParameterEvent,
                                     [PARAMETER_EVENTS_QOS])
        mode = self._params.values['reliability']
        if mode == 'auto':
            # A reliable reader does not match a best-effort writer; rosbag2 decides alike.
            reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
        else:
            reliable = mode == 'reliable'
        durable = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
        # A reliable topic is taken KEEP_ALL: if this node falls behind, the publisher's
        # history holds what it has not yet taken (a lockstep publisher waits for it), so a
        # sample is lost only when a real-time publisher's history overflows.
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
            depth=self._params.values['queue_depth'],
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if durable
                        else DurabilityPolicy.VOLATILE))
        if topic.msgtype != msgtype or topic.conn is None:
            topic.msgtype = msgtype
            topic.qos = [to_bag_qos(q) for q in offered]
            self._connect(topic)
        sub = self.create_subscription(cls, topic.name, self._callback(topic), qos, raw=True)
        if topic.name != PARAMETER_EVENTS:
            self._raw.append((topic, sub))
        topic.subscribed = True

    # -- parameter snapshots -------------------------------------------------------------

    def _query(self, snap: _Snapshot) -> None:
        if snap.list_client is None:
            snap.list_client = self.create_client(ListParameters, f'{snap.name}/list_parameters')
            snap.get_client = self.create_client(GetParameters, f'{snap.name}/get_parameters')
        if not (snap.list_client.service_is_ready() and snap.get_client.service_is_ready()):
            return
        snap.pending = True
        snap.sent_at = time.monotonic()
        snap.attempt += 1
        attempt = snap.attempt
        future = snap.list_client.call_async(ListParameters.Request(depth=0))
        future.add_done_callback(lambda f: self._listed(snap, attempt, f))

    def _listed(self, snap: _Snapshot, attempt: int, future: Future) -> None:
        if attempt != snap.attempt or snap.done or snap.get_client is None:
            return
        result = future.result()
        if result is None or self.closed:
            snap.pending = False
            return
        names = list(result.result.names)
        req = GetParameters.Request(names=names)
        snap.sent_at = time.monotonic()
        fut = snap.get_client.call_async(req)
        fut.add_done_callback(lambda f: self._got(snap, attempt, names, f))

    def _got(self, snap: _Snapshot, attempt: int, names: list[str], future: Future) -> None:
        if attempt != snap.attempt or snap.done:
            return
        snap.pending = False
        result = future.result()
        if result is None or self._writer is None:
            return
        params = [ParameterMsg(name=n, value=v) for n, v in zip(names, result.values)]
        known = self._known.setdefault(snap.name, {})
        for prm in params:
            # An event that arrived while the query was on its way is newer: keep it.
            known.setdefault(prm.name, prm)
        self._write_parameters(snap.name, params, time.time_ns())
        snap.done = True
        # Every entity costs the executor time at each wake-up: drop the clients now.
        self.destroy_client(snap.list_client)
        self.destroy_client(snap.get_client)
        snap.list_client = snap.get_client = None

    # -- status --------------------------------------------------------------------------

    def _publish_status(self) -> None:
        if self.closed:
            return
        values: dict[str, object] = {'bag': self._bag_path()}
        values.update((f'messages {t.name}', t.count) for t in self._topics.values())
        values.update((f'durable {t.name}', t.durable) for t in self._topics.values())
        values['parameters of'] = ','.join(
            sorted(s.name for s in self._snapshots.values() if s.done))
        self._status_pub.publish(diagnostics(self, self.get_fully_qualified_name(),
                                             DiagnosticStatus.OK, f'recording into {self.path}',
                                             values))


def main(args: list[str] | None = None) -> int:
    """``recorder`` executable: record until SIGINT, SIGTERM or ``duration``; close the bag."""
    # rclpy 7.1.6's EventsExecutor was measured here: it never delivered to subscriptions
    # created after add_node and crashed on shutdown (SystemError), so not that one.
    return run([Recorder], args, executor_kind='single', loop_node=False)


if __name__ == '__main__':
    sys.exit(main())
