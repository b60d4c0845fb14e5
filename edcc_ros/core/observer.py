"""Exact energy observer of a sampled controller (paper eq. 1).

Sign convention (docs/conventions.md): ``f`` is the force with which the controller resists the
device, so ``f * dx`` is the work done *on* the controller and the observed energy is the
energy the controller has absorbed. ``E >= 0`` means the interaction has been passive so far.
"""

from __future__ import annotations

import math


class EnergyObserver:
    """Integrates ``E[k] = E[k-1] + f[k-1] * (x[k] - x[k-1])`` (eq. 1).

    Because the force is held constant between samples (zero-order hold), this sum is the
    exact work of the held force along the sampled path, whatever happens between samples.
    The force passed in must be the one actually applied over the interval (after
    passivation and saturation), not the one that was requested.
    """

    __slots__ = ('energy', '_x_prev')

    def __init__(self) -> None:
        self.energy = 0.0
        self._x_prev = math.nan

    def reset(self) -> None:
        """Forget all history: the next sample starts a new integration at E = 0."""
        self.energy = 0.0
        self._x_prev = math.nan

    def update(self, position: float, applied_force_prev: float) -> float:
        """Add the work of ``applied_force_prev`` over the step ending at ``position``.

        :param position: the sampled coordinate x[k] [m or rad].
        :param applied_force_prev: the force f[k-1] held over [k-1, k] [N or N·m].
        :returns: E[k] [J].
        """
        if not (math.isfinite(position) and math.isfinite(applied_force_prev)):
            raise ValueError(
                f'observer input must be finite: position={position!r}, '
                f'applied_force_prev={applied_force_prev!r}')
        if self._x_prev == self._x_prev:  # NaN marks the first sample
            self.energy += applied_force_prev * (position - self._x_prev)
        self._x_prev = position
        return self.energy
