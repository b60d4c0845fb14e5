"""The edcc serial protocol, versions 2 and 3: frames, CRC, codecs (docs/serial-protocol.md).

A frame is ``A5 5A TYPE LEN PAYLOAD[LEN] CRC_LO CRC_HI``. The CRC is CRC-16/CCITT-FALSE over
``TYPE LEN PAYLOAD``; every multi-byte field is little-endian (as on the common MCUs, so
firmware can copy a packed struct). :class:`FrameDecoder` is incremental: feed it whatever
bytes arrived, take out complete frames; on any inconsistency it drops one byte and scans for
the next sync pair, so a corrupted or truncated frame costs at most that frame.

Version 2 carries one axis; version 3 carries N = 1..:data:`MAX_AXES` axes per frame, with
N told by the device in its HELLO_ACK_N. A host asks for version 3 first and falls back to
version 2 when the device answers with a plain HELLO_ACK, so a device of today runs exactly
today's frames. The N-axis codecs write into preallocated frames (:class:`CommandNFrame`,
:class:`SampleNFrame`) and decode into preallocated objects, so a 1 kHz loop allocates no
container per sample for them.

Both sides use this module: the driver (host side) and the emulator (device side).
"""

from __future__ import annotations

from dataclasses import dataclass
import struct
from typing import Mapping, Sequence

#: The 1-axis protocol (today's frames).
PROTOCOL_VERSION = 2
#: The N-axis protocol; a host that speaks it also speaks version 2.
PROTOCOL_VERSION_N = 3
#: Most axes a version 3 frame carries: SAMPLE_N is 9 + 6 N bytes, at most MAX_PAYLOAD.
MAX_AXES = 6
SYNC = b'\xa5\x5a'
#: Largest payload any frame type of version 2 has, with room for additive growth.
MAX_PAYLOAD = 48
#: Bytes a frame adds around its payload: sync (2), type, length, CRC (2).
OVERHEAD = 6

# Frame types. Host -> device have the high bit clear, device -> host set.
HELLO = 0x01
COMMAND = 0x02
GOODBYE = 0x03
HELLO_ACK = 0x81
SAMPLE = 0x82
# Version 3 (N axes).
COMMAND_N = 0x04
LIMITS = 0x05
HELLO_ACK_N = 0x83
SAMPLE_N = 0x84

# COMMAND flags.
FLAG_ENABLE = 0x01
FLAG_TIMED = 0x02          # apply over exactly the interval from sample apply_at, or never

# SAMPLE status bits.
STATUS_ENABLED = 0x01      # the amplifier is enabled and the command is being applied
STATUS_WATCHDOG = 0x02     # the device watchdog has zeroed the motor (no command in time)
STATUS_FAULT = 0x04        # a device-side fault (amplifier, over-current, limit switch)
STATUS_RX_ERROR = 0x08     # the device rejected a frame since the previous sample
STATUS_MISSED = 0x10       # timed mode, no command was due for the interval before: 0 applied
STATUS_LATE = 0x20         # a timed command arrived after its sample since the previous one
STATUS_LIMITED = 0x40      # v3: the device clipped a command to its LIMITS since the previous

#: Timed commands a device keeps waiting for their sample (apply_at at most this far ahead).
TIMED_WINDOW = 8

#: Full scale of the i16 actuator command: +-32767 is +-100 % of the amplifier range.
COMMAND_FULL_SCALE = 32767

_HELLO = struct.Struct('<BHH')          # version, sample_period_us, watchdog_ms
_COMMAND = struct.Struct('<HBhH')       # seq, flags, command, apply_at
_SAMPLE = struct.Struct('<HIihBH')      # seq, t_us, counts, applied, status, last_cmd_seq
_HELLO_N = struct.Struct('<BHHB')       # version, sample_period_us, watchdog_ms, axes
_COMMAND_N = struct.Struct('<HBH')      # seq, flags, apply_at; then i16 command[N]
_SAMPLE_N = struct.Struct('<HIBH')      # seq, t_us, status, last_cmd_seq; i32 counts[N],
#                                         then i16 applied[N]
_I16 = struct.Struct('<h')
_U16 = struct.Struct('<H')
_I32 = struct.Struct('<i')

#: Payload length of every frame type of version 2.
PAYLOAD_LENGTHS: dict[int, int] = {
    HELLO: _HELLO.size, COMMAND: _COMMAND.size, GOODBYE: 0,
    HELLO_ACK: _HELLO.size, SAMPLE: _SAMPLE.size,
}
#: Frame types each side accepts.
HOST_RECEIVES: dict[int, int] = {t: PAYLOAD_LENGTHS[t] for t in (HELLO_ACK, SAMPLE)}
DEVICE_RECEIVES: dict[int, int] = {t: PAYLOAD_LENGTHS[t] for t in (HELLO, COMMAND, GOODBYE)}


def check_axes(axes: int) -> int:
    """``axes`` if a version 3 frame can carry it, else a one-line ValueError."""
    if isinstance(axes, bool) or int(axes) != axes or not 1 <= axes <= MAX_AXES:
        raise ValueError(f'a device has 1..{MAX_AXES} axes, got {axes!r}')
    return int(axes)


def command_n_length(axes: int) -> int:
    """COMMAND_N payload length for ``axes`` axes."""
    return _COMMAND_N.size + 2 * check_axes(axes)


def sample_n_length(axes: int) -> int:
    """SAMPLE_N payload length for ``axes`` axes."""
    return _SAMPLE_N.size + 6 * check_axes(axes)


def host_receives_n(axes: int) -> dict[int, int]:
    """What a version 3 host accepts in a session with ``axes`` axes (and while it
    negotiates: both acknowledgements)."""
    return {**HOST_RECEIVES, HELLO_ACK_N: _HELLO_N.size, SAMPLE_N: sample_n_length(axes)}


def device_receives_n(axes: int) -> dict[int, int]:
    """What a version 3 device of ``axes`` axes accepts (the version 2 frames too)."""
    return {**DEVICE_RECEIVES, COMMAND_N: command_n_length(axes), LIMITS: 2 * axes}


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes | bytearray | memoryview, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR.

    The check value (CRC of ``b'123456789'``) is 0x29B1.
    """
    table = _CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ b]
    return crc


def encode_frame(frame_type: int, payload: bytes = b'') -> bytes:
    """One complete frame around ``payload``."""
    if not 0 <= frame_type <= 0xFF:
        raise ValueError(f'frame type must be a byte, got {frame_type!r}')
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f'payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}')
    body = bytes((frame_type, len(payload))) + payload
    return SYNC + body + crc16_ccitt_false(body).to_bytes(2, 'little')


@dataclass(frozen=True)
class Hello:
    """HELLO (host -> device) and HELLO_ACK (device -> host, the values in effect)."""

    version: int
    sample_period_us: int
    watchdog_ms: int


@dataclass(frozen=True)
class Command:
    """COMMAND: an actuator command in i16 full-scale units.

    :param timed: False: held from the device's next sample on (zero-order hold). True:
        applied over exactly the interval that starts at the sample numbered ``apply_at``,
        and dropped if that sample has passed.
    :param apply_at: SAMPLE ``seq`` at which a timed command takes effect (0 if untimed).
    """

    seq: int
    enable: bool
    command: int
    timed: bool = False
    apply_at: int = 0


@dataclass(frozen=True)
class Sample:
    """SAMPLE: one encoder reading and what the device applied over the interval before it.

    :param seq: sample sequence number, +1 per sample, wraps at 2^16.
    :param timestamp_us: device clock at sampling [us], wraps at 2^32.
    :param counts: encoder count (signed, x1/x2/x4 decoded as configured in the device).
    :param applied: actuator command held over the interval that ended at this sample [i16].
    :param status: ``STATUS_*`` bits.
    :param last_command_seq: ``seq`` of the last COMMAND the device accepted.
    """

    seq: int
    timestamp_us: int
    counts: int
    applied: int
    status: int
    last_command_seq: int


def encode_hello(hello: Hello, ack: bool = False) -> bytes:
    return encode_frame(HELLO_ACK if ack else HELLO, _HELLO.pack(
        hello.version, hello.sample_period_us, hello.watchdog_ms))


def decode_hello(payload: bytes) -> Hello:
    return Hello(*_HELLO.unpack(payload))


def clamp_command(command: int) -> int:
    """Clip an i16 command to +-COMMAND_FULL_SCALE (-32768 is not a valid command)."""
    return max(-COMMAND_FULL_SCALE, min(COMMAND_FULL_SCALE, int(command)))


def encode_command(seq: int, enable: bool, command: int, apply_at: int = -1) -> bytes:
    """A COMMAND frame; ``command`` is clipped to full scale, so no frame can exceed it.

    :param apply_at: -1 for an untimed (held) command, else the SAMPLE ``seq`` (mod 2^16) at
        which the timed command takes effect.
    """
    flags = FLAG_ENABLE if enable else 0
    if apply_at >= 0:
        flags |= FLAG_TIMED
    return encode_frame(COMMAND, _COMMAND.pack(
        seq & 0xFFFF, flags, clamp_command(command), apply_at & 0xFFFF if apply_at >= 0 else 0))


def decode_command(payload: bytes) -> Command:
    seq, flags, command, apply_at = _COMMAND.unpack(payload)
    return Command(seq, bool(flags & FLAG_ENABLE), command, bool(flags & FLAG_TIMED), apply_at)


def samples_ahead(seq: int, current: int) -> int:
    """How many samples ``seq`` lies after ``current``, both mod 2^16: in [-2^15, 2^15)."""
    d = (seq - current) & 0xFFFF
    return d - 0x10000 if d >= 0x8000 else d


def encode_sample(sample: Sample) -> bytes:
    return encode_frame(SAMPLE, _SAMPLE.pack(
        sample.seq & 0xFFFF, sample.timestamp_us & 0xFFFFFFFF, sample.counts,
        clamp_command(sample.applied), sample.status & 0xFF, sample.last_command_seq & 0xFFFF))


def decode_sample(payload: bytes) -> Sample:
    return Sample(*_SAMPLE.unpack(payload))


@dataclass(frozen=True)
class HelloN:
    """HELLO_ACK_N (device -> host, version 3): the values in effect and the axis count."""

    version: int
    sample_period_us: int
    watchdog_ms: int
    axes: int


def encode_hello_n(hello: HelloN) -> bytes:
    return encode_frame(HELLO_ACK_N, _HELLO_N.pack(
        hello.version, hello.sample_period_us, hello.watchdog_ms, hello.axes))


def decode_hello_n(payload: bytes) -> HelloN:
    return HelloN(*_HELLO_N.unpack(payload))


def _seal(frame: bytearray) -> bytearray:
    """Write the CRC of a complete frame buffer into its last two bytes."""
    end = len(frame) - 2
    _U16.pack_into(frame, end, crc16_ccitt_false(memoryview(frame)[2:end]))
    return frame


def _frame_buffer(frame_type: int, length: int) -> bytearray:
    frame = bytearray(OVERHEAD + length)
    frame[0:2] = SYNC
    frame[2] = frame_type
    frame[3] = length
    return frame


def encode_limits(limits: Sequence[int]) -> bytes:
    """LIMITS: per axis the largest |command| the device may apply, 0..COMMAND_FULL_SCALE."""
    check_axes(len(limits))
    return encode_frame(LIMITS, b''.join(
        _U16.pack(max(0, min(COMMAND_FULL_SCALE, int(v)))) for v in limits))


def decode_limits(payload: bytes) -> list[int]:
    return [_U16.unpack_from(payload, 2 * j)[0] for j in range(len(payload) // 2)]


class CommandNFrame:
    """A reusable COMMAND_N frame of ``axes`` axes: :meth:`pack` rewrites it in place.

    ``frame`` is the bytes to send (valid until the next :meth:`pack`).
    """

    def __init__(self, axes: int) -> None:
        self.axes = check_axes(axes)
        self.frame = _frame_buffer(COMMAND_N, command_n_length(axes))

    def pack(self, seq: int, enable: bool, commands: Sequence[int],
             apply_at: int = -1) -> bytearray:
        """Like :func:`encode_command`, one command per axis (each clipped to full scale)."""
        flags = FLAG_ENABLE if enable else 0
        if apply_at >= 0:
            flags |= FLAG_TIMED
        f = self.frame
        _COMMAND_N.pack_into(f, 4, seq & 0xFFFF, flags, apply_at & 0xFFFF if apply_at >= 0 else 0)
        off = 4 + _COMMAND_N.size
        for j in range(self.axes):
            _I16.pack_into(f, off + 2 * j, clamp_command(commands[j]))
        return _seal(f)


class CommandN:
    """A decoded COMMAND_N, overwritten in place by :meth:`decode` (``command`` per axis)."""

    def __init__(self, axes: int) -> None:
        self.axes = check_axes(axes)
        self.seq = 0
        self.enable = False
        self.timed = False
        self.apply_at = 0
        self.command = [0] * axes

    def decode(self, payload: bytes | bytearray | memoryview) -> 'CommandN':
        seq, flags, apply_at = _COMMAND_N.unpack_from(payload)
        self.seq, self.apply_at = seq, apply_at
        self.enable, self.timed = bool(flags & FLAG_ENABLE), bool(flags & FLAG_TIMED)
        off = _COMMAND_N.size
        cmd = self.command
        for j in range(self.axes):
            cmd[j] = _I16.unpack_from(payload, off + 2 * j)[0]
        return self


class SampleNFrame:
    """A reusable SAMPLE_N frame of ``axes`` axes (device side): :meth:`pack` in place."""

    def __init__(self, axes: int) -> None:
        self.axes = check_axes(axes)
        self.frame = _frame_buffer(SAMPLE_N, sample_n_length(axes))

    def pack(self, seq: int, timestamp_us: int, status: int, last_command_seq: int,
             counts: Sequence[int], applied: Sequence[int]) -> bytearray:
        f, n = self.frame, self.axes
        _SAMPLE_N.pack_into(f, 4, seq & 0xFFFF, timestamp_us & 0xFFFFFFFF, status & 0xFF,
                            last_command_seq & 0xFFFF)
        off = 4 + _SAMPLE_N.size
        for j in range(n):
            _I32.pack_into(f, off + 4 * j, counts[j])
            _I16.pack_into(f, off + 4 * n + 2 * j, clamp_command(applied[j]))
        return _seal(f)


class SampleN:
    """A decoded SAMPLE_N, overwritten in place by :meth:`decode` (``counts`` and
    ``applied`` per axis; fields as :class:`Sample`)."""

    def __init__(self, axes: int) -> None:
        self.axes = check_axes(axes)
        self.seq = 0
        self.timestamp_us = 0
        self.status = 0
        self.last_command_seq = 0
        self.counts = [0] * axes
        self.applied = [0] * axes

    def decode(self, payload: bytes | bytearray | memoryview) -> 'SampleN':
        self.seq, self.timestamp_us, self.status, self.last_command_seq = \
            _SAMPLE_N.unpack_from(payload)
        n, off = self.axes, _SAMPLE_N.size
        counts, applied = self.counts, self.applied
        for j in range(n):
            counts[j] = _I32.unpack_from(payload, off + 4 * j)[0]
            applied[j] = _I16.unpack_from(payload, off + 4 * n + 2 * j)[0]
        return self


class FrameDecoder:
    """Incremental frame parser with resynchronisation and error counters.

    :param accepted: frame type -> payload length this side accepts; a frame of another type
        or length is a framing error (a valid CRC on it cannot make it valid).

    Counters (monotonic): ``frames`` decoded, ``crc_errors``, ``frame_errors`` (unknown type
    or wrong length), ``discarded_bytes`` (bytes skipped while resynchronising).
    """

    def __init__(self, accepted: Mapping[int, int]) -> None:
        self._accepted = dict(accepted)
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.frame_errors = 0
        self.discarded_bytes = 0

    def reset(self) -> None:
        """Drop buffered bytes (after a reconnect); counters are kept."""
        self._buf.clear()

    def accept(self, accepted: Mapping[int, int]) -> None:
        """Accept these frame types and lengths from now on (a version 3 session's N)."""
        self._accepted = dict(accepted)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data

    def _discard(self, n: int) -> None:
        del self._buf[:n]
        self.discarded_bytes += n

    def next_frame(self) -> tuple[int, bytes] | None:
        """The next complete valid frame as (type, payload), or None until more bytes come."""
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                # Keep a trailing 0xA5: it may be the first half of the next sync pair.
                keep = 1 if buf and buf[-1] == SYNC[0] else 0
                if len(buf) > keep:
                    self._discard(len(buf) - keep)
                return None
            if start:
                self._discard(start)
            if len(buf) < 4:
                return None
            frame_type, length = buf[2], buf[3]
            if self._accepted.get(frame_type) != length:
                # Checked before waiting for the body, so a corrupted length cannot stall
                # the stream while it waits for bytes that belong to the next frames.
                self.frame_errors += 1
                self._discard(1)
                continue
            end = 4 + length + 2
            if len(buf) < end:
                return None
            crc = buf[end - 2] | (buf[end - 1] << 8)
            if crc16_ccitt_false(memoryview(buf)[2:end - 2]) != crc:
                self.crc_errors += 1
                self._discard(1)
                continue
            payload = bytes(buf[4:end - 2])
            del buf[:end]
            self.frames += 1
            return frame_type, payload


class SequenceTracker:
    """Counts repeated and skipped sample sequence numbers (16-bit, wrapping).

    ``accept(seq)`` returns the number of samples missed before this one (0 normally), or -1
    if this sample is a repeat or older than the last one accepted, which must be dropped.
    """

    def __init__(self) -> None:
        self._last = -1
        self.repeated = 0
        self.skipped = 0

    def reset(self) -> None:
        """Start over (after a handshake the device numbers from 0); counters are kept."""
        self._last = -1

    def accept(self, seq: int) -> int:
        if self._last < 0:
            self._last = seq
            return 0
        delta = (seq - self._last) & 0xFFFF
        if delta == 0 or delta >= 0x8000:
            self.repeated += 1
            return -1
        self._last = seq
        self.skipped += delta - 1
        return delta - 1
