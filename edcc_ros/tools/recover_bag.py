"""Rewrite what survives of a bag cut off by SIGKILL (or a crash) as a complete bag.

Usage: ``recover_bag BAG NEW``

A bag whose recorder was killed has no ``metadata.yaml`` and, for mcap, no index or footer,
so readers refuse it. What the recorder had made durable is still in the file (docs/
recording.md):

- mcap: every complete chunk record (the recorder closes one every ``flush_period``) with the
  schemas, channels and messages in it; a chunk cut off mid-write is dropped;
- sqlite3: every committed transaction (the recorder commits every ``flush_period``); SQLite
  rolls an interrupted one back when the file is opened.

The survivors are written with ``rosbags`` to NEW, in the same storage format, with the
recorded message definitions and offered QoS. Only ``rosbags`` is needed (no rclpy).
"""

from __future__ import annotations

import argparse
from binascii import crc32
from dataclasses import dataclass
from pathlib import Path
import sqlite3
import struct
import sys
from typing import Any, Iterator, Sequence

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import get_typestore, Stores

from edcc_ros.core.validation import ParameterError

_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
MCAP_MAGIC = b'\x89MCAP0\r\n'


@dataclass
class _Channel:
    topic: str
    msgtype: str
    msgdef: str
    serialization: str
    qos: str
    rihs01: str = ''


def _string(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return buf[pos + 4:pos + 4 + n].decode(), pos + 4 + n


def _records(buf: bytes, pos: int, end: int) -> Iterator[tuple[int, bytes]]:
    """(opcode, body) of each complete record in ``buf[pos:end]``; stops at a cut-off one."""
    while pos + 9 <= end:
        op = buf[pos]
        (size,) = _U64.unpack_from(buf, pos + 1)
        if pos + 9 + size > end:
            return
        yield op, buf[pos + 9:pos + 9 + size]
        pos += 9 + size


def _mcap(path: Path) -> tuple[dict[int, _Channel], list[tuple[int, int, bytes]]]:
    buf = path.read_bytes()
    if not buf.startswith(MCAP_MAGIC):
        raise ParameterError(f'{path} is not an mcap file')
    schemas: dict[int, tuple[str, str]] = {}
    channels: dict[int, _Channel] = {}
    messages: list[tuple[int, int, bytes]] = []

    def take(op: int, body: bytes) -> None:
        if op == 0x03:  # schema: id, name, encoding, data
            (sid,) = _U16.unpack_from(body, 0)
            name, p = _string(body, 2)
            _, p = _string(body, p)
            data, _ = _string(body, p)
            schemas[sid] = (name, data)
        elif op == 0x04:  # channel: id, schema id, topic, encoding, metadata map
            cid, sid = struct.unpack_from('<HH', body, 0)
            topic, p = _string(body, 4)
            encoding, p = _string(body, p)
            (mlen,) = _U32.unpack_from(body, p)
            p, end = p + 4, p + 4 + mlen
            meta: dict[str, str] = {}
            while p < end:
                key, p = _string(body, p)
                value, p = _string(body, p)
                meta[key] = value
            name, data = schemas[sid]
            channels[cid] = _Channel(topic, name, data, encoding,
                                     meta.get('offered_qos_profiles', ''))
        elif op == 0x05:  # message: channel, sequence, log time, publish time, data
            cid, _, log_time, _ = struct.unpack_from('<HIQQ', body, 0)
            messages.append((cid, log_time, body[22:]))

    for op, body in _records(buf, len(MCAP_MAGIC), len(buf)):
        if op == 0x06:  # chunk: start, end, size, crc, compression, records
            _, _, size, crc = struct.unpack_from('<QQQI', body, 0)
            compression, p = _string(body, 28)
            (rlen,) = _U64.unpack_from(body, p)
            records = body[p + 8:p + 8 + rlen]
            if compression:
                raise ParameterError(f'{path}: compressed chunks ({compression}) not supported')
            if len(records) != size or (crc and crc32(records) != crc):
                break
            for sub_op, sub in _records(records, 0, len(records)):
                take(sub_op, sub)
        elif op == 0x0F:  # data end: what follows is the summary of a closed file
            break
        else:
            take(op, body)
    return channels, messages


def _sqlite3(path: Path) -> tuple[dict[int, _Channel], list[tuple[int, int, bytes]]]:
    # Opening rolls back a transaction the killed writer left in its journal.
    con = sqlite3.connect(path)
    try:
        defs = {row[0]: row[1] for row in con.execute(
            'SELECT topic_type, encoded_message_definition FROM message_definitions')}
        channels = {
            row[0]: _Channel(row[1], row[2], defs.get(row[2], ''), row[3], row[4], row[5])
            for row in con.execute('SELECT id, name, type, serialization_format, '
                                   'offered_qos_profiles, type_description_hash FROM topics')}
        messages = [(int(r[0]), int(r[1]), bytes(r[2])) for r in con.execute(
            'SELECT topic_id, timestamp, data FROM messages ORDER BY id')]
    finally:
        con.close()
    return channels, messages


def recover(src: Path, dst: Path) -> dict[str, int]:
    """Write the complete part of the bag ``src`` to the new bag ``dst``; counts per topic."""
    mcaps, dbs = sorted(src.glob('*.mcap')), sorted(src.glob('*.db3'))
    if len(mcaps) + len(dbs) != 1:
        raise ParameterError(f'{src}: expected one .mcap or .db3 file')
    if mcaps:
        plugin, (channels, messages) = StoragePlugin.MCAP, _mcap(mcaps[0])
    else:
        plugin, (channels, messages) = StoragePlugin.SQLITE3, _sqlite3(dbs[0])
    typestore: Any = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    with Writer(dst, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for cid, ch in channels.items():
            rihs01 = ch.rihs01 or typestore.hash_rihs01(ch.msgtype)
            conns[cid] = writer.add_connection(
                ch.topic, ch.msgtype, msgdef=ch.msgdef, rihs01=rihs01,
                serialization_format=ch.serialization,
                offered_qos_profiles=parse_qos(ch.qos) if ch.qos else ())
            counts[ch.topic] = 0
        for cid, stamp, data in messages:
            if cid in conns:
                writer.write(conns[cid], stamp, data)
                counts[channels[cid].topic] += 1
    return counts


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='recover_bag', description=__doc__.splitlines()[0])
    ap.add_argument('bag', type=Path, help='the cut-off bag directory')
    ap.add_argument('new', type=Path, help='the complete bag to create (must not exist)')
    args = ap.parse_args(argv)
    try:
        counts = recover(args.bag, args.new)
    # The bag is the user's file: what it lacks, and what reading it fails on, is theirs.
    except (ParameterError, OSError, sqlite3.Error) as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    for topic, n in counts.items():
        print(f'{topic}: {n}')
    print(f'wrote {args.new} ({sum(counts.values())} messages)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
