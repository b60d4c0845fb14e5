"""Joint-space <-> device-space conversion of a 1-DOF device: encoder in, torque out.

The joint is rotary (rad, N·m) or linear (m, N); ``transmission_ratio`` is the motor angle
per joint unit: 10 for a 10:1 gear or cable drive onto a lever [rad/rad], ``1 / r`` for a
capstan of radius ``r`` driving a linear stage [rad/m]. Then

* position: ``q = direction * (counts - zero_offset_counts) * resolution`` with
  ``resolution = 2 pi / (pulses_per_rev * decoding * transmission_ratio)``, so every position
  is an exact multiple of the encoder resolution (as the passivation's memory assumes);
* effort: the joint effort at full-scale actuator command is
  ``full_scale_effort = amplifier_scale * torque_constant * transmission_ratio``
  (amplifier current at full scale [A] x motor constant [N·m/A] x ratio), and the command is
  the signed fraction ``u = direction * effort / full_scale_effort`` in [-1, 1].

Saturation is at ``min(max_effort, full_scale_effort)``; the driver publishes the effort the
device reports as applied, i.e. after saturation and command quantization.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from edcc_ros.core.validation import positive

DECODINGS = (1, 2, 4)


@dataclass(frozen=True)
class JointConversion:
    """Encoder and actuator scaling of one joint.

    :param pulses_per_rev: encoder lines per motor revolution (e.g. 1024).
    :param decoding: quadrature decoding factor, 1, 2 or 4 (counts per line).
    :param transmission_ratio: motor angle per joint unit [rad/rad or rad/m].
    :param direction: +1, or -1 if positive motor motion is negative joint motion.
    :param zero_offset_counts: encoder count at which the joint position is 0.
    :param torque_constant: motor torque constant [N·m/A].
    :param amplifier_scale: amplifier output at full-scale command [A].
    :param max_effort: largest joint effort ever commanded [N·m or N].
    """

    pulses_per_rev: int = 1024
    decoding: int = 4
    transmission_ratio: float = 10.0
    direction: int = 1
    zero_offset_counts: int = 0
    torque_constant: float = 0.05
    amplifier_scale: float = 5.0
    max_effort: float = 2.0

    def __post_init__(self) -> None:
        if isinstance(self.pulses_per_rev, bool) or int(self.pulses_per_rev) != \
                self.pulses_per_rev or self.pulses_per_rev < 1:
            raise ValueError(f'pulses_per_rev must be an integer >= 1, '
                             f'got {self.pulses_per_rev!r}')
        if self.decoding not in DECODINGS:
            raise ValueError(f'decoding must be 1, 2 or 4, got {self.decoding!r}')
        if self.direction not in (1, -1):
            raise ValueError(f'direction must be +1 or -1, got {self.direction!r}')
        if int(self.zero_offset_counts) != self.zero_offset_counts:
            raise ValueError(f'zero_offset_counts must be an integer, '
                             f'got {self.zero_offset_counts!r}')
        positive('transmission_ratio', self.transmission_ratio)
        positive('torque_constant', self.torque_constant)
        positive('amplifier_scale', self.amplifier_scale)
        positive('max_effort', self.max_effort)

    @property
    def resolution(self) -> float:
        """Joint position per encoder count [rad or m]."""
        return 2.0 * math.pi / (self.pulses_per_rev * self.decoding * self.transmission_ratio)

    @property
    def full_scale_effort(self) -> float:
        """Joint effort at full-scale actuator command [N·m or N]."""
        return self.amplifier_scale * self.torque_constant * self.transmission_ratio

    @property
    def effort_limit(self) -> float:
        """The saturation actually in force: ``min(max_effort, full_scale_effort)``."""
        return min(self.max_effort, self.full_scale_effort)

    def position(self, counts: int) -> float:
        """Joint position [rad or m] of an encoder count."""
        return self.direction * (counts - self.zero_offset_counts) * self.resolution

    def counts(self, position: float) -> int:
        """Encoder count of a true joint position (what a device reads; the emulator's side).

        The count is the floor of the position in counts, as an incremental encoder has its
        edges at multiples of the resolution.
        """
        return int(math.floor(self.direction * position / self.resolution)) \
            + self.zero_offset_counts

    def command(self, effort: float) -> tuple[float, bool]:
        """Actuator command in [-1, 1] for a joint effort, and whether it saturated.

        A non-finite effort is a bug upstream; it yields 0 and counts as saturated, so nothing
        but a finite command within the limit can ever leave.
        """
        if not math.isfinite(effort):
            return 0.0, True
        limit = self.effort_limit
        saturated = False
        if effort > limit:
            effort, saturated = limit, True
        elif effort < -limit:
            effort, saturated = -limit, True
        return self.direction * effort / self.full_scale_effort, saturated

    def effort(self, command: float) -> float:
        """Joint effort [N·m or N] of an actuator command in [-1, 1]."""
        return self.direction * command * self.full_scale_effort

    def with_zero(self, counts: int) -> 'JointConversion':
        """A copy homed so that ``counts`` is position 0."""
        return JointConversion(self.pulses_per_rev, self.decoding, self.transmission_ratio,
                               self.direction, int(counts), self.torque_constant,
                               self.amplifier_scale, self.max_effort)


def conversion_for(resolution: float, max_effort: float, pulses_per_rev: int = 1024,
                   decoding: int = 4, torque_constant: float = 0.05) -> JointConversion:
    """A device whose encoder resolution and effort limit are those of a scenario.

    The transmission ratio is chosen so that ``pulses_per_rev`` x ``decoding`` gives
    ``resolution`` (the pendulum's 1024 ppr x4 behind 10:1 gives exactly 10), and the
    amplifier so that full scale is 1.25 x ``max_effort`` (headroom above the saturation).
    """
    positive('resolution', resolution)
    positive('max_effort', max_effort)
    ratio = 2.0 * math.pi / (pulses_per_rev * decoding * resolution)
    amplifier = 1.25 * max_effort / (torque_constant * ratio)
    return JointConversion(pulses_per_rev, decoding, ratio, 1, 0, torque_constant, amplifier,
                           max_effort)
