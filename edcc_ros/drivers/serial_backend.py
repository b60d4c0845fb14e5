"""The serial backend: the edcc serial protocol (docs/serial-protocol.md) over pyserial.

Works with a USB CDC-ACM microcontroller (``/dev/ttyACM0``), a USB-UART bridge
(``/dev/ttyUSB0``) and the device emulator's pseudo-terminal alike.

It asks for protocol version 3 (N axes) and falls back to version 2 when the device answers
with a version 2 acknowledgement, so a 1-axis device of version 2 runs exactly the frames it
always did; ``protocol=2`` (a backend option) starts at version 2, as a host of version 2.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

from edcc_ros.core.device.backend import Backend, DeviceSample, LinkError
from edcc_ros.core.validation import ParameterError
from edcc_ros.core.device.protocol import (COMMAND_FULL_SCALE, CommandNFrame, decode_hello,
                                           decode_hello_n, decode_sample, encode_command,
                                           encode_frame, encode_hello, encode_limits,
                                           FrameDecoder, GOODBYE, Hello, HELLO_ACK, HELLO_ACK_N,
                                           host_receives_n, HOST_RECEIVES, MAX_AXES,
                                           PROTOCOL_VERSION, PROTOCOL_VERSION_N, SAMPLE,
                                           SAMPLE_N, SampleN, SequenceTracker,
                                           STATUS_RX_ERROR)

#: How long one blocking read waits at most [s]; read_sample loops up to its own timeout.
READ_SLICE = 0.005
#: A device that does not take a frame for this long is a link failure [s]. Longer than the
#: device watchdog is harmless: the device has zeroed its motor by then.
WRITE_TIMEOUT = 0.2


def _open_pyserial(port: str, baudrate: int) -> Any:
    import serial  # type: ignore[import-untyped]  # here: the pure parts never need pyserial
    return serial.Serial(port, baudrate, timeout=READ_SLICE, write_timeout=WRITE_TIMEOUT)


def to_wire(command: float) -> int:
    """i16 wire value of a command in [-1, 1]: clipped, truncated towards zero, so the wire
    value never exceeds the saturated command the driver computed."""
    if not math.isfinite(command):
        return 0
    command = max(-1.0, min(1.0, command))
    return int(command * COMMAND_FULL_SCALE)


class SerialBackend(Backend):
    """Host side of the edcc serial protocol.

    :param port: serial device path.
    :param baudrate: line rate [baud] (ignored by USB CDC-ACM and pseudo-terminals).
    :param handshake_timeout: how long to wait for HELLO_ACK [s].
    :param protocol: the highest protocol version to ask for, ``3`` (N axes, falls back to
        2) or ``2`` (1 axis only).
    :param serial_factory: ``(port, baudrate) -> serial-like`` (tests pass a fake); the
        object needs ``read``, ``write``, ``in_waiting``, ``reset_input_buffer``, ``close``.
    """

    timed_commands = True

    def __init__(self, port: str, baudrate: int = 1_000_000, handshake_timeout: str = '0.5',
                 serial_factory: Callable[[str, int], Any] | None = None,
                 protocol: str = str(PROTOCOL_VERSION_N)) -> None:
        self.port = port
        self.baudrate = int(baudrate)
        self.handshake_timeout = float(handshake_timeout)
        if not self.handshake_timeout > 0.0:
            raise ParameterError(f'handshake_timeout must be > 0 s, got {handshake_timeout!r}')
        if str(protocol) not in (str(PROTOCOL_VERSION), str(PROTOCOL_VERSION_N)):
            raise ParameterError(f'protocol must be {PROTOCOL_VERSION} or '
                                 f'{PROTOCOL_VERSION_N}, got {protocol!r}')
        self.max_version = int(protocol)
        #: The version of the session (after :meth:`open`).
        self.version = PROTOCOL_VERSION
        self._factory = serial_factory or _open_pyserial
        self._ser: Any = None
        self.decoder = FrameDecoder(HOST_RECEIVES)
        self.sequence = SequenceTracker()
        self.device_rx_errors = 0
        self.handshakes = 0
        self._seq = 0
        # Version 3: the frames of the session's axis count, reused every sample.
        self._cmd_n: CommandNFrame | None = None
        self._sample_n: SampleN | None = None
        self._dev_sample: DeviceSample | None = None
        self._wire = [0]
        self._one = [0.0]

    # -- low level -------------------------------------------------------------------------
    def _read_some(self) -> None:
        ser = self._ser
        if ser is None:
            raise LinkError('port not open')
        try:
            data = ser.read(max(1, ser.in_waiting))
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, ...: all fatal
            raise LinkError(f'read failed: {exc}') from exc
        if data:
            self.decoder.feed(data)

    def _write(self, data: bytes | bytearray) -> None:
        ser = self._ser
        if ser is None:
            raise LinkError('port not open')
        try:
            ser.write(data)
        except Exception as exc:  # noqa: BLE001
            raise LinkError(f'write failed: {exc}') from exc

    # -- Backend ---------------------------------------------------------------------------
    def open(self, sample_period: float, watchdog: float) -> str:
        self.close()
        try:
            self._ser = self._factory(self.port, self.baudrate)
            self._ser.reset_input_buffer()
        except Exception as exc:  # noqa: BLE001 - absent port, permission, busy
            self._ser = None
            raise LinkError(f'cannot open {self.port}: {exc}') from exc
        self.decoder.reset()
        self.sequence.reset()
        period_us = int(round(sample_period * 1e6))
        watchdog_ms = max(1, int(round(watchdog * 1e3)))
        if not 0 < period_us <= 0xFFFF or watchdog_ms > 0xFFFF:
            self.close()
            raise LinkError(f'sample period {sample_period} s or watchdog {watchdog} s out of '
                            'the protocol range')
        version = self.max_version
        # Both acknowledgements while negotiating; SAMPLE_N of the axes of the last session
        # (stale samples from before the HELLO are skipped, not counted as errors).
        self.decoder.accept(host_receives_n(self.axes) if version >= PROTOCOL_VERSION_N
                            else HOST_RECEIVES)
        deadline = time.monotonic() + self.handshake_timeout
        next_hello = 0.0
        axes = 1
        try:
            while True:
                now = time.monotonic()
                if now > deadline:
                    raise LinkError(f'no HELLO_ACK from {self.port} within '
                                    f'{self.handshake_timeout:g} s')
                if now >= next_hello:
                    self._write(encode_hello(Hello(version, period_us, watchdog_ms)))
                    next_hello = now + 0.1
                self._read_some()
                frame = self.decoder.next_frame()
                while frame is not None and frame[0] not in (HELLO_ACK, HELLO_ACK_N):
                    frame = self.decoder.next_frame()   # samples of a previous session
                if frame is None:
                    continue
                if frame[0] == HELLO_ACK_N and version >= PROTOCOL_VERSION_N:
                    ack_n = decode_hello_n(frame[1])
                    ack = Hello(ack_n.version, ack_n.sample_period_us, ack_n.watchdog_ms)
                    axes = ack_n.axes
                    if ack.version != PROTOCOL_VERSION_N:
                        raise LinkError(f'device speaks protocol version {ack.version}, '
                                        f'driver {PROTOCOL_VERSION} or {PROTOCOL_VERSION_N}')
                    if not 1 <= axes <= MAX_AXES:
                        raise LinkError(f'device reports {axes} axes, the protocol carries '
                                        f'1..{MAX_AXES}')
                elif frame[0] == HELLO_ACK_N:
                    continue            # an answer to an earlier HELLO of version 3
                else:
                    ack = decode_hello(frame[1])
                    if version > PROTOCOL_VERSION:
                        # A device that does not serve version 3 to this host (a 1-axis
                        # device of version 2): ask again in version 2, at once.
                        version = PROTOCOL_VERSION
                        next_hello = 0.0
                        continue
                    if ack.version != PROTOCOL_VERSION:
                        raise LinkError(f'device speaks protocol version {ack.version}, '
                                        f'driver {PROTOCOL_VERSION}' + (
                                            f' or {PROTOCOL_VERSION_N}'
                                            if self.max_version > PROTOCOL_VERSION else ''))
                if ack.sample_period_us != period_us:
                    raise LinkError(f'device samples every {ack.sample_period_us} us, '
                                    f'driver asked for {period_us} us')
                if ack.watchdog_ms == 0 or ack.watchdog_ms > watchdog_ms:
                    raise LinkError(f'device watchdog {ack.watchdog_ms} ms, driver asked for '
                                    f'at most {watchdog_ms} ms')
                break
        except LinkError:
            self.close()
            raise
        self.handshakes += 1
        self.version = ack.version
        self.axes = axes
        if ack.version >= PROTOCOL_VERSION_N:
            self.decoder.accept(host_receives_n(axes))
            if self._cmd_n is None or self._cmd_n.axes != axes:
                self._cmd_n = CommandNFrame(axes)
                self._sample_n = SampleN(axes)
                self._dev_sample = DeviceSample(0, 0, 0, 0.0, 0, 0, [0] * axes, [0.0] * axes)
                self._wire = [0] * axes
            return (f'{self.port}: protocol v{ack.version}, {axes} axes, '
                    f'{ack.sample_period_us} us period, device watchdog {ack.watchdog_ms} ms')
        self.decoder.accept(HOST_RECEIVES)
        return (f'{self.port}: protocol v{ack.version}, {ack.sample_period_us} us period, '
                f'device watchdog {ack.watchdog_ms} ms')

    def read_sample(self, timeout: float) -> DeviceSample | None:
        deadline = time.monotonic() + timeout
        decoder = self.decoder
        while True:
            frame = decoder.next_frame()
            while frame is not None:
                if frame[0] == SAMPLE_N and self.version >= PROTOCOL_VERSION_N:
                    sample = self._read_sample_n(frame[1])
                    if sample is not None:
                        return sample
                elif frame[0] == SAMPLE and self.version == PROTOCOL_VERSION:
                    s = decode_sample(frame[1])
                    gap = self.sequence.accept(s.seq)
                    if gap >= 0:
                        if s.status & STATUS_RX_ERROR:
                            self.device_rx_errors += 1
                        return DeviceSample(s.seq, s.timestamp_us, s.counts,
                                            s.applied / COMMAND_FULL_SCALE, s.status, gap)
                frame = decoder.next_frame()      # a repeat, or a late HELLO_ACK: skip
            if time.monotonic() >= deadline:
                return None
            self._read_some()

    def _read_sample_n(self, payload: bytes) -> DeviceSample | None:
        s, out = self._sample_n, self._dev_sample
        assert s is not None and out is not None
        s.decode(payload)
        gap = self.sequence.accept(s.seq)
        if gap < 0:
            return None
        if s.status & STATUS_RX_ERROR:
            self.device_rx_errors += 1
        counts, applied = out.axis_counts, out.axis_applied
        assert isinstance(counts, list) and isinstance(applied, list)
        for j in range(s.axes):
            counts[j] = s.counts[j]
            applied[j] = s.applied[j] / COMMAND_FULL_SCALE
        out.seq = s.seq
        out.timestamp_us = s.timestamp_us
        out.status = s.status
        out.skipped = gap
        out.counts = counts[0]
        out.applied = applied[0]
        return out

    def write_command(self, enable: bool, command: float, apply_at: int = -1) -> None:
        if self.version >= PROTOCOL_VERSION_N:
            self._one[0] = command
            self.write_commands(enable, self._one, apply_at)
            return
        frame = encode_command(self._seq, enable, to_wire(command), apply_at)
        self._seq = (self._seq + 1) & 0xFFFF
        self._write(frame)

    def write_commands(self, enable: bool, commands: Sequence[float],
                       apply_at: int = -1) -> None:
        if self.version < PROTOCOL_VERSION_N:
            super().write_commands(enable, commands, apply_at)
            return
        frame, wire = self._cmd_n, self._wire
        assert frame is not None
        if len(commands) != frame.axes:
            raise ValueError(f'the device has {frame.axes} axes, got {len(commands)} commands')
        for j in range(frame.axes):
            wire[j] = to_wire(commands[j])
        self._write(frame.pack(self._seq, enable, wire, apply_at))
        self._seq = (self._seq + 1) & 0xFFFF

    def set_limits(self, limits: Sequence[float]) -> None:
        """Version 3: send LIMITS (each |command| limit in [0, 1], truncated like a command,
        so the device's clip never cuts below what the driver's saturation lets through)."""
        if self.version < PROTOCOL_VERSION_N:
            return
        if len(limits) != self.axes:
            raise ValueError(f'the device has {self.axes} axes, got {len(limits)} limits')
        self._write(encode_limits([to_wire(abs(v)) for v in limits]))

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is None:
            return
        try:
            if self.version >= PROTOCOL_VERSION_N and self._cmd_n is not None:
                zero = bytes(self._cmd_n.pack(self._seq, False, [0] * self._cmd_n.axes))
            else:
                zero = encode_command(self._seq, False, 0)
            ser.write(zero + encode_frame(GOODBYE))
        except Exception:  # noqa: BLE001 - the port may already be gone
            pass
        try:
            ser.close()
        except Exception:  # noqa: BLE001
            pass

    def counters(self) -> dict[str, int]:
        d = self.decoder
        return {'frame_errors': d.frame_errors, 'crc_errors': d.crc_errors,
                'discarded_bytes': d.discarded_bytes, 'frames': d.frames,
                'repeated_samples': self.sequence.repeated,
                'device_rx_errors': self.device_rx_errors, 'handshakes': self.handshakes}
