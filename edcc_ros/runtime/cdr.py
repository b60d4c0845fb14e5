"""CDR of ``sensor_msgs/JointState`` in one ``struct.pack``: the DDS copies of the sample streams.

rclpy's ``serialize_message`` converts the Python message to its C struct field by field
before Fast CDR writes it (about 5 us a message here, docs/inprocess.md). Every message of the
haptic loop is a JointState whose *shape* (frame id, joint names, array lengths) never changes
from one sample to the next; only the stamp and the values do. So :class:`JointStateEncoder`
builds, once per shape, a :class:`struct.Struct` whose constant parts (encapsulation header,
strings, sequence lengths, alignment padding) are precomputed bytes, and a sample is one
``pack`` of the stamp and the values. The bytes are those of ``serialize_message``
(``test_cdr.py`` compares them over random messages); any other shape simply gets a new
struct.

The layout is plain CDR (XCDR1, little endian, as rmw_fastrtps writes it): a 4-byte
encapsulation header, then each field aligned to its size relative to the end of that header;
a string is its length with the terminating NUL, its UTF-8 bytes and the NUL; a sequence is
its length, then its elements (doubles aligned to 8 when there is at least one).
"""

from __future__ import annotations

import struct
from typing import Any, Sequence

#: CDR_LE encapsulation, options 0.
ENCAPSULATION = b'\x00\x01\x00\x00'


class _Layout:
    """Builds the constant parts of one shape, tracking the CDR offset (after the header)."""

    def __init__(self) -> None:
        self.offset = 0
        self.fmt = ['<4s']
        self.blocks: list[bytes] = [ENCAPSULATION]
        self._pending = bytearray()

    def _const(self, data: bytes) -> None:
        self._pending += data
        self.offset += len(data)

    def _align(self, size: int) -> None:
        self._const(b'\x00' * (-self.offset % size))

    def _close(self) -> None:
        if self._pending:
            self.fmt.append(f'{len(self._pending)}s')
            self.blocks.append(bytes(self._pending))
            self._pending = bytearray()

    def uint32(self, value: int) -> None:
        self._align(4)
        self._const(struct.pack('<I', value))

    def string(self, value: str) -> None:
        data = value.encode()
        self.uint32(len(data) + 1)
        self._const(data + b'\x00')

    def stamp(self) -> None:
        """Two 4-byte fields packed per message (sec, nanosec): always at offset 0."""
        assert self.offset == 0
        self._close()
        self.fmt.append('iI')
        self.offset += 8

    def doubles(self, n: int) -> None:
        """A float64 sequence of ``n``: its length is constant, its values packed."""
        self.uint32(n)
        if n:
            self._align(8)
            self._close()
            self.fmt.append(f'{n}d')
            self.offset += 8 * n

    def build(self) -> tuple[struct.Struct, list[bytes]]:
        self._close()
        return struct.Struct(''.join(self.fmt)), self.blocks


class JointStateEncoder:
    """``encode(msg)`` == ``rclpy.serialization.serialize_message(msg)`` for a JointState."""

    __slots__ = ('_frame', '_names', '_lengths', '_pack', '_blocks', '_kind')

    def __init__(self) -> None:
        self._frame: str | None = None
        self._names: list[str] = []
        self._lengths = (-1, -1, -1)
        self._pack: Any = None
        self._blocks: list[bytes] = []
        #: 3: position, velocity and effort all non-empty (a sample); 1: only position (the
        #: passivation's state); 0: any other shape
        self._kind = 0

    def _shape(self, frame: str, names: Sequence[str], lengths: tuple[int, int, int]) -> None:
        lay = _Layout()
        lay.stamp()
        lay.string(frame)
        lay.uint32(len(names))
        for name in names:
            lay.string(name)
        for n in lengths:
            lay.doubles(n)
        st, blocks = lay.build()
        self._frame, self._names, self._lengths = frame, list(names), lengths
        self._pack, self._blocks = st.pack, blocks
        self._kind = 3 if all(lengths) else 1 if lengths[0] and not any(lengths[1:]) else 0

    def encode(self, msg: Any) -> bytes:
        """The CDR of ``msg`` (a sensor_msgs/JointState)."""
        header = msg.header
        pos, vel, eff = msg.position, msg.velocity, msg.effort
        lengths = (len(pos), len(vel), len(eff))
        if lengths != self._lengths or header.frame_id != self._frame or \
                msg.name != self._names:
            self._shape(header.frame_id, msg.name, lengths)
        stamp = header.stamp
        b = self._blocks
        # The constant blocks alternate with the packed values (see _Layout): header,
        # stamp, [frame .. first length], values, [next length], values, ...
        if self._kind == 3:
            return self._pack(  # type: ignore[no-any-return]
                b[0], stamp.sec, stamp.nanosec, b[1], *pos, b[2], *vel, b[3], *eff)
        if self._kind == 1:
            return self._pack(  # type: ignore[no-any-return]
                b[0], stamp.sec, stamp.nanosec, b[1], *pos, b[2])
        return self._generic(b, stamp.sec, stamp.nanosec, pos, vel, eff)

    def _generic(self, b: list[bytes], sec: int, nanosec: int, *arrays: Sequence[float]) -> bytes:
        """Shapes with an empty array: the constant blocks merge differently."""
        args: list[Any] = [b[0], sec, nanosec]
        blocks = iter(b[1:])
        args.append(next(blocks))
        for values in arrays:
            if values:
                args.extend(values)
                nxt = next(blocks, None)
                if nxt is not None:
                    args.append(nxt)
        return self._pack(*args)  # type: ignore[no-any-return]
