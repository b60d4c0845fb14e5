"""A 1-DOF haptic device behind a pseudo-terminal, speaking the device side of the protocol.

It runs one of the core's plant models (default: the Section IV pendulum, 1024 ppr x4 encoder
behind 10:1) in real time, so ``device_driver`` with ``port`` set to the emulator's port
cannot tell it from a microcontroller on USB serial. It implements the whole device side of
docs/serial-protocol.md: handshake, sampling at the period agreed, held and timed commands
on the device loop every device runs (:class:`edcc_ros.core.device.loop.DeviceLoop`: a timed
command acts over exactly the interval it names, or never; in timed mode an interval without
one gets zero), and its own watchdog (no command for ``watchdog_ms`` zeroes the motor).

The library the tests and the ``device_emulator`` command (:mod:`edcc_ros.tools.device_emulator`)
share. The port is a symlink (``link``) to the current pty, so it can "come back" under the
same name after :meth:`DeviceEmulator.close_port` (tests unplug the device that way).
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass
import errno
import os
import select
import threading
import time
import tty
from typing import Sequence, TextIO

from edcc_ros.core.device.conversion import conversion_for, JointConversion
from edcc_ros.core.device.loop import DeviceLoop, TIMED
from edcc_ros.core.device.protocol import (COMMAND, COMMAND_FULL_SCALE, decode_command,
                                           decode_hello, DEVICE_RECEIVES, encode_hello,
                                           encode_sample, FrameDecoder, GOODBYE, HELLO, Hello,
                                           PROTOCOL_VERSION, Sample, samples_ahead,
                                           STATUS_ENABLED, STATUS_LATE, STATUS_MISSED,
                                           STATUS_RX_ERROR, STATUS_WATCHDOG)
from edcc_ros.core.plants import Plant
from edcc_ros.core.scenarios import get_scenario


@dataclass(frozen=True)
class CommandRecord:
    """A COMMAND the emulator received.

    :param tick: samples the device had sent when it arrived (it applies from the next one).
    :param time: emulator monotonic clock at arrival [s].
    :param apply_at: for a timed command, the SAMPLE seq it was for; -1 if untimed.
    :param late: a timed command that arrived after its sample (dropped).
    """

    tick: int
    time: float
    seq: int
    enable: bool
    command: int
    apply_at: int = -1
    late: bool = False


class DeviceEmulator:
    """The device side of the protocol around a plant, on a pty, in its own thread.

    :param plant: the plant; its ``dt`` is the only sample period this device accepts.
    :param conversion: its encoder and amplifier (counts from position, effort from command).
    :param link: path of a symlink to the pty (stable across :meth:`close_port` and
        :meth:`open_port`); None to use the pty's own name.
    :param default_watchdog_ms: device watchdog if the host asks for 0 [ms].
    :param version: protocol version it speaks (tests set a wrong one).
    :param hold: start with the plant held still (a hand on the lever) until ``hold`` is set
        False; it samples and talks meanwhile. Lets a test close the loop before the motion.
    """

    MAX_WATCHDOG_MS = 1000

    def __init__(self, plant: Plant, conversion: JointConversion, link: str | None = None,
                 default_watchdog_ms: int = 50, version: int = PROTOCOL_VERSION,
                 hold: bool = False) -> None:
        self.plant = plant
        self.hold = hold
        self.conversion = conversion
        self.link = link
        self.default_watchdog_ms = default_watchdog_ms
        self.version = version
        self.period_us = int(round(getattr(plant, 'dt') * 1e6))
        self.records: list[CommandRecord] = []
        #: Per sample sent (while streaming, not held): encoder count and the command held
        #: over the interval that ended at it, i.e. the device's own truth for energy checks.
        self.sample_counts = array('q')
        self.sample_applied = array('i')
        self.watchdog_trips = 0
        self.handshakes = 0
        self.tick = 0
        self._lock = threading.Lock()
        self._master: int | None = None
        self._slave: int | None = None
        self.port = ''
        self._decoder = FrameDecoder(DEVICE_RECEIVES)
        self._streaming = False
        self._watchdog_s = default_watchdog_ms * 1e-3
        self._enable = False
        self._last_cmd_seq = 0
        self._last_cmd_time = 0.0
        self._tripped = False
        # The device's timing, in wire units (COMMAND counts): held and timed commands.
        self.loop = DeviceLoop(plant, self.period_us * 1e-6, timing=TIMED,
                               actuator=self._effort)
        self._missed_flag = False
        self._late_flag = False
        self._rx_errors_seen = 0
        self._t0 = time.monotonic()
        self._next_tick = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def missed(self) -> int:
        """Timed mode: intervals without a command due (zero applied)."""
        return self.loop.unanswered

    @property
    def late(self) -> int:
        """Timed commands that came after their sample (dropped)."""
        return self.loop.late

    def _effort(self, command: float) -> float:
        return self.conversion.effort(command / COMMAND_FULL_SCALE)

    # -- the port --------------------------------------------------------------------------
    def open_port(self) -> str:
        """Create a new pty (raw), point ``link`` at it, and return the port path."""
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        name = os.ttyname(slave)
        if self.link:
            tmp = f'{self.link}.{os.getpid()}.tmp'
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(name, tmp)
            os.replace(tmp, self.link)     # atomic: the driver never sees a half-made link
        with self._lock:
            self._master, self._slave = master, slave
            self._decoder.reset()
            self._streaming = False
        self.port = self.link or name
        return self.port

    def close_port(self) -> None:
        """Unplug: close the pty (the driver's reads fail) and remove the link."""
        with self._lock:
            master, slave = self._master, self._slave
            self._master = self._slave = None
            self._stop_streaming()
        if self.link and os.path.lexists(self.link):
            os.unlink(self.link)
        for fd in (master, slave):
            if fd is not None:
                os.close(fd)

    # -- running ---------------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self.run, name='device_emulator', daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.close_port()

    def commands(self) -> list[CommandRecord]:
        with self._lock:
            return list(self.records)

    def run(self) -> None:
        """The device's main loop, until :meth:`stop`: deadline ticks while streaming."""
        period = self.period_us * 1e-6
        while not self._stop.is_set():
            if not self._streaming:
                self._poll(0.01)
                continue
            now = time.monotonic()
            if now < self._next_tick:
                self._poll(self._next_tick - now)
                continue
            self._tick(now)
            self._next_tick += period
            if now - self._next_tick > 5 * period:
                self._next_tick = now + period     # overrun: no catch-up burst

    def _poll(self, timeout: float) -> None:
        master = self._master
        if master is None:
            time.sleep(timeout)
            return
        try:
            ready, _, _ = select.select([master], [], [], timeout)
            if not ready:
                return
            data = os.read(master, 4096)
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EIO, errno.EBADF):
                time.sleep(timeout)
                return
            raise
        self._decoder.feed(data)
        now = time.monotonic()
        while (frame := self._decoder.next_frame()) is not None:
            self._handle(frame[0], frame[1], now)

    def _write(self, data: bytes) -> None:
        master = self._master
        if master is None:
            return
        try:
            os.write(master, data)
        except OSError:
            pass   # nobody reading, buffer full or unplugged: a UART drops bytes too

    def _stop_streaming(self) -> None:
        if self._streaming and self.sample_applied and self.sample_applied[-1] != 0:
            # The motor is de-energised now, between two ticks: the record says so with the
            # last encoder reading (no motion, so no work), or it would end at the torque of
            # the tick before, which the device no longer applies.
            self.sample_counts.append(self.sample_counts[-1])
            self.sample_applied.append(0)
        self._streaming = False
        self._enable = False
        # A new session starts from a zeroed motor: its first SAMPLE must not report the
        # previous session's command, nor its flags.
        self.loop.reset()
        self._missed_flag = self._late_flag = False

    def _handle(self, frame_type: int, payload: bytes, now: float) -> None:
        if frame_type == HELLO:
            hello = decode_hello(payload)
            wd = hello.watchdog_ms or self.default_watchdog_ms
            wd = min(wd, self.MAX_WATCHDOG_MS)
            ok = hello.version == self.version and hello.sample_period_us == self.period_us
            self._write(encode_hello(Hello(self.version, self.period_us, wd), ack=True))
            if not ok:
                self._stop_streaming()
                return
            self.handshakes += 1
            self._watchdog_s = wd * 1e-3
            self._stop_streaming()
            self._streaming = True
            self._last_cmd_time = now
            self._tripped = False
            self._next_tick = now + self.period_us * 1e-6
        elif frame_type == COMMAND:
            cmd = decode_command(payload)
            value = cmd.command if cmd.enable else 0
            late = False
            loop = self.loop
            if cmd.timed:
                # From wire seq (mod 2^16) to the loop's sample index.
                late = not loop.timed(value, loop.next_sample + samples_ahead(
                    cmd.apply_at, loop.next_sample & 0xFFFF))
                self._late_flag |= late
            else:
                # An untimed command (zero, disable, a host without timing) overrides any
                # timed ones still waiting: a stop must act at the next sample.
                loop.hold(value)
            with self._lock:
                self.records.append(CommandRecord(self.tick, now, cmd.seq, cmd.enable,
                                                  cmd.command, cmd.apply_at if cmd.timed
                                                  else -1, late))
            self._enable = cmd.enable
            self._last_cmd_seq = cmd.seq
            self._last_cmd_time = now
            self._tripped = False
        elif frame_type == GOODBYE:
            self._stop_streaming()

    def _tick(self, now: float) -> None:
        """Sample k: report the encoder and what was applied over [k-1, k]; then apply over
        [k, k+1] the timed command for k (timed mode; zero if there is none) or the newest held
        one, or zero if disabled or the watchdog tripped."""
        if not self._tripped and now - self._last_cmd_time > self._watchdog_s:
            self._tripped = True
            self.watchdog_trips += 1
        errors = self._decoder.crc_errors + self._decoder.frame_errors
        status = STATUS_ENABLED if self._enable and not self._tripped else 0
        if self._tripped:
            status |= STATUS_WATCHDOG
        if errors != self._rx_errors_seen:
            self._rx_errors_seen = errors
            status |= STATUS_RX_ERROR
        if self._missed_flag:
            status |= STATUS_MISSED
            self._missed_flag = False
        if self._late_flag:
            status |= STATUS_LATE
            self._late_flag = False
        loop = self.loop
        counts = self.conversion.counts(self.plant.position)
        applied = int(loop.applied)
        if not self.hold:
            self.sample_counts.append(counts)
            self.sample_applied.append(applied)
        self._write(encode_sample(Sample(
            loop.next_sample & 0xFFFF, int((now - self._t0) * 1e6), counts, applied, status,
            self._last_cmd_seq)))
        # This tick begins the next interval, and the plant moves over it at once.
        loop.enabled = self._enable and not self._tripped
        unanswered = loop.unanswered
        loop.tick()
        self._missed_flag = loop.unanswered != unanswered
        loop.step(move=not self.hold)
        self.tick += 1


def device_energy(emulator: DeviceEmulator) -> tuple[list[float], list[float]]:
    """(positions, energy) per sample from the device's own record: the energy absorbed by
    the controller, ``E[k] = E[k-1] + f[k-1] (x[k] - x[k-1])`` (eq. 1) with the force the
    device actually applied and the positions its encoder reported, over every sample."""
    conv = emulator.conversion
    xs = [conv.position(c) for c in emulator.sample_counts]
    energy = [0.0] * len(xs)
    for k in range(1, len(xs)):
        f = -conv.effort(emulator.sample_applied[k] / COMMAND_FULL_SCALE)
        energy[k] = energy[k - 1] + f * (xs[k] - xs[k - 1])
    return xs, energy


def write_log(records: Sequence[CommandRecord], out: TextIO) -> None:
    out.write('tick,time,seq,enable,command,apply_at,late\n')
    for r in records:
        out.write(f'{r.tick},{r.time:.6f},{r.seq},{int(r.enable)},{r.command},{r.apply_at},'
                  f'{int(r.late)}\n')


def scenario_emulator(scenario: str, *, link: str | None = None, watchdog_ms: int = 50,
                      hold: bool = False) -> DeviceEmulator:
    """The emulator of ``scenario``'s plant, encoder resolution and effort limit.

    A scenario without encoder quantization gets 1 um counts, one without an effort limit
    10 N of full scale: a device has both.
    """
    sc = get_scenario(scenario)
    resolution = sc.resolution if sc.resolution > 0 else 1e-6
    max_effort = sc.max_effort if sc.max_effort != float('inf') else 10.0
    return DeviceEmulator(sc.make_plant(), conversion_for(resolution, max_effort), link,
                          watchdog_ms, hold=hold)


def driver_parameters(emulator: DeviceEmulator) -> dict[str, str]:
    """The ``device_driver`` parameters that match ``emulator`` (``port`` once it is open)."""
    conv = emulator.conversion
    return {'port': emulator.port, 'rate_hz': str(1e6 / emulator.period_us),
            'pulses_per_rev': str(conv.pulses_per_rev), 'decoding': str(conv.decoding),
            'transmission_ratio': repr(conv.transmission_ratio),
            'torque_constant': str(conv.torque_constant),
            'amplifier_scale': repr(conv.amplifier_scale), 'max_effort': str(conv.max_effort)}


def save_record(emulator: DeviceEmulator, path: str) -> None:
    """Write the per-sample device record to ``path`` (.npz: counts, applied, position,
    energy)."""
    import numpy as np
    xs, energy = device_energy(emulator)
    np.savez(path, counts=np.array(emulator.sample_counts),
             applied=np.array(emulator.sample_applied), position=np.array(xs),
             energy=np.array(energy))
