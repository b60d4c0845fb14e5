"""The hardware backend interface of ``device_driver``: what a lab implements for its device.

A backend moves *device-space* values: encoder counts in, a normalized actuator command in
[-1, 1] out, for each of the device's :attr:`Backend.axes` axes (1 unless :meth:`Backend.open`
found more). Everything joint-space (resolution, transmission, torque constant, saturation,
homing, velocity) is the driver's, so a backend is only I/O. The driver calls, from one
real-time thread:

1. :meth:`Backend.open` once per connection (handshake; the device starts sampling);
2. :meth:`Backend.read_sample` once per sample: it blocks until the device's next sample or
   the timeout. The *device* paces the loop: return samples as they come, one per call;
3. :meth:`Backend.write_commands` (one command per axis; for one axis it calls
   :meth:`Backend.write_command`) when a fresh command arrives, and after each sample while
   the output is zero (a keep-alive);
4. :meth:`Backend.close` on shutdown or after a link error (the driver has sent zero first).

Any failure of the link raises :class:`LinkError`; the driver then zeroes its command, reports
the fault, and retries :meth:`open` periodically. A backend must make the device zero its
motor by itself when commands stop arriving (a device watchdog of ``watchdog`` seconds).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Sequence


class LinkError(Exception):
    """The link to the device failed (port gone, handshake refused, I/O error)."""


@dataclass
class DeviceSample:
    """One sample as the device reports it (an N-axis backend may reuse one object: the
    driver reads it before asking for the next).

    :param seq: sample number, +1 per sample (wrapping is the backend's business: report
        the number of samples lost in ``skipped``).
    :param timestamp_us: device clock at sampling [us].
    :param counts: encoder count.
    :param applied: actuator command actually held over the interval that ended at this
        sample, in [-1, 1] (0 if the device disabled or watchdog-zeroed the motor).
    :param status: ``protocol.STATUS_*`` bits (enabled, watchdog, fault, rx error).
    :param skipped: samples lost between the previous one and this one.
    :param axis_counts: with several axes, the count of each (``counts`` is axis 0's);
        empty for a 1-axis backend.
    :param axis_applied: with several axes, the applied command of each, in [-1, 1].
    """

    seq: int
    timestamp_us: int
    counts: int
    applied: float
    status: int
    skipped: int = 0
    axis_counts: Sequence[int] = ()
    axis_applied: Sequence[float] = ()


class Backend(ABC):
    """One device connection. Constructed with the driver's ``port``, ``baudrate`` and the
    ``key=value`` pairs of its ``backend_options`` parameter as string keyword arguments.

    ``timed_commands``: whether the device can apply a command over exactly the sample
    interval it names (``apply_at``) and zero over an interval with none. Only then can the
    driver's ``command_delay`` be set, and only then is the transport delay the passivation
    predicts across a constant (docs/device-driver.md, "Timed commands").
    """

    timed_commands = False
    #: Axes of the device connected (set by :meth:`open` for a device that reports several).
    axes = 1

    @abstractmethod
    def open(self, sample_period: float, watchdog: float) -> str:
        """Connect, handshake, and start sampling every ``sample_period`` [s].

        :param watchdog: the device must zero its motor if no command arrives for this long
            [s].
        :returns: a one-line description of the device (for the log and diagnostics).
        :raises LinkError: if the device is absent or refuses the handshake.
        """

    @abstractmethod
    def read_sample(self, timeout: float) -> DeviceSample | None:
        """The next sample, or None if none came within ``timeout`` [s].

        :raises LinkError: if the link failed.
        """

    @abstractmethod
    def write_command(self, enable: bool, command: float, apply_at: int = -1) -> None:
        """Send the actuator command ``command`` in [-1, 1] (already saturated by the driver)
        with the amplifier ``enable`` flag.

        :param apply_at: -1: the device holds it from its next sample until the next command
            (and drops any timed ones waiting). Otherwise (only if ``timed_commands``): apply
            it over exactly the interval that starts at the sample whose ``seq`` is
            ``apply_at`` (mod 2^16), and never if that sample has passed.
        :raises LinkError: if the link failed.
        """

    def write_commands(self, enable: bool, commands: Sequence[float],
                       apply_at: int = -1) -> None:
        """One command per axis, as :meth:`write_command`; every axis gets the same
        ``enable`` and ``apply_at``. The default serves a 1-axis backend.

        :raises LinkError: if the link failed.
        """
        if len(commands) != 1:
            raise ValueError(f'{type(self).__name__} drives 1 axis, got {len(commands)} '
                             'commands')
        self.write_command(enable, commands[0], apply_at)

    def set_limits(self, limits: Sequence[float]) -> None:
        """The largest |command| in [0, 1] each axis may apply, for a device that enforces
        it too (defence in depth: the driver saturates every command itself). Default: none.

        :raises LinkError: if the link failed.
        """

    @abstractmethod
    def close(self) -> None:
        """Leave the motor zeroed and release the port. Must not raise."""

    def counters(self) -> dict[str, int]:
        """Link error counters for diagnostics (monotonic), e.g. ``crc_errors``."""
        return {}
