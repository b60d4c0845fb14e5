"""Velocity estimation from sampled positions, as a device driver does it.

The passivation sees exactly this estimate (it is what ``joint_states.velocity`` carries), so
simulation and hardware share one implementation.
"""

from __future__ import annotations

import math

from edcc_ros.core.validation import non_negative, positive


class VelocityEstimator:
    """Backward difference followed by an optional first-order low-pass.

    ``v_raw[k] = (x[k] - x[k-1]) / dt``; with a cutoff ``f_c`` > 0 Hz,
    ``v[k] = v[k-1] + a (v_raw[k] - v[k-1])`` with ``a = 1 - exp(-2 pi f_c dt)``, the exact
    discretization of ``tau dv/dt = v_raw - v`` for a held input. ``cutoff_hz = 0`` turns the
    filter off (pure backward difference). The first sample reports 0.
    """

    __slots__ = ('dt', 'cutoff_hz', '_alpha', '_x_prev', 'velocity')

    def __init__(self, dt: float, cutoff_hz: float = 0.0) -> None:
        self.dt = positive('dt', dt)
        self.cutoff_hz = non_negative('velocity cutoff_hz', cutoff_hz)
        self._alpha = 1.0 if cutoff_hz == 0.0 else -math.expm1(-2.0 * math.pi * cutoff_hz * dt)
        self._x_prev = math.nan
        self.velocity = 0.0

    def reset(self) -> None:
        self._x_prev = math.nan
        self.velocity = 0.0

    def update(self, position: float) -> float:
        """Feed x[k] [m or rad]; returns the velocity estimate v[k] [m/s or rad/s]."""
        prev = self._x_prev
        self._x_prev = position
        if prev != prev:
            self.velocity = 0.0
            return 0.0
        raw = (position - prev) / self.dt
        if self._alpha == 1.0:
            self.velocity = raw
        else:
            self.velocity += self._alpha * (raw - self.velocity)
        return self.velocity
