"""The serial backend: the edcc serial protocol (docs/serial-protocol.md) over pyserial.

Works with a USB CDC-ACM microcontroller (``/dev/ttyACM0``), a USB-UART bridge
(``/dev/ttyUSB0``) and the device emulator's pseudo-terminal alike.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable

from edcc_ros.core.device.backend import Backend, DeviceSample, LinkError
from edcc_ros.core.validation import ParameterError
from edcc_ros.core.device.protocol import (COMMAND_FULL_SCALE, decode_hello, decode_sample,
                                           encode_command, encode_frame, encode_hello,
                                           FrameDecoder, GOODBYE, Hello, HELLO_ACK,
                                           HOST_RECEIVES, PROTOCOL_VERSION, SAMPLE,
                                           SequenceTracker, STATUS_RX_ERROR)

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
    :param serial_factory: ``(port, baudrate) -> serial-like`` (tests pass a fake); the
        object needs ``read``, ``write``, ``in_waiting``, ``reset_input_buffer``, ``close``.
    """

    timed_commands = True

    def __init__(self, port: str, baudrate: int = 1_000_000, handshake_timeout: str = '0.5',
                 serial_factory: Callable[[str, int], Any] | None = None) -> None:
        self.port = port
        self.baudrate = int(baudrate)
        self.handshake_timeout = float(handshake_timeout)
        if not self.handshake_timeout > 0.0:
            raise ParameterError(f'handshake_timeout must be > 0 s, got {handshake_timeout!r}')
        self._factory = serial_factory or _open_pyserial
        self._ser: Any = None
        self.decoder = FrameDecoder(HOST_RECEIVES)
        self.sequence = SequenceTracker()
        self.device_rx_errors = 0
        self.handshakes = 0
        self._seq = 0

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

    def _write(self, data: bytes) -> None:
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
        hello = encode_hello(Hello(PROTOCOL_VERSION, period_us, watchdog_ms))
        deadline = time.monotonic() + self.handshake_timeout
        next_hello = 0.0
        try:
            while True:
                now = time.monotonic()
                if now > deadline:
                    raise LinkError(f'no HELLO_ACK from {self.port} within '
                                    f'{self.handshake_timeout:g} s')
                if now >= next_hello:
                    self._write(hello)
                    next_hello = now + 0.1
                self._read_some()
                frame = self.decoder.next_frame()
                while frame is not None and frame[0] != HELLO_ACK:
                    frame = self.decoder.next_frame()   # samples of a previous session
                if frame is None:
                    continue
                ack = decode_hello(frame[1])
                if ack.version != PROTOCOL_VERSION:
                    raise LinkError(f'device speaks protocol version {ack.version}, '
                                    f'driver {PROTOCOL_VERSION}')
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
        return (f'{self.port}: protocol v{ack.version}, {ack.sample_period_us} us period, '
                f'device watchdog {ack.watchdog_ms} ms')

    def read_sample(self, timeout: float) -> DeviceSample | None:
        deadline = time.monotonic() + timeout
        decoder = self.decoder
        while True:
            frame = decoder.next_frame()
            while frame is not None:
                if frame[0] == SAMPLE:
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

    def write_command(self, enable: bool, command: float, apply_at: int = -1) -> None:
        frame = encode_command(self._seq, enable, to_wire(command), apply_at)
        self._seq = (self._seq + 1) & 0xFFFF
        self._write(frame)

    def close(self) -> None:
        ser, self._ser = self._ser, None
        if ser is None:
            return
        try:
            ser.write(encode_command(self._seq, False, 0) + encode_frame(GOODBYE))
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
