"""The sparse error-energy memory of EDCC (paper eqs. 3, 4, 5 and 12).

The memory maps error values to the energy the controller held when that error was first
visited. A sampled trajectory is continuous, so every error between the smallest and the
largest one recorded so far is a *revisit* (eq. 4) and is answered by linear interpolation
(eq. 5); only an error outside that range is new (eq. 3). The stored set therefore only ever
grows at its two ends, and this class keeps it as two append-only Python lists:

* ``_up_keys`` / ``_up_energy``: errors >= the origin (0), ascending;
* ``_down_keys`` / ``_down_energy``: errors < the origin, stored *negated* so that they are
  ascending too and new, more negative errors are appended.

A record is an amortised O(1) append and a lookup is one ``bisect`` (O(log n)); nothing is
copied or re-sorted per sample.

**Bound.** With ``resolution`` > 0 a new end is recorded only once it extends the visited
range by more than half of ``resolution`` (set it to the encoder resolution: quantized
positions cannot differ by less anyway), so there are at most ``2 range / resolution + 1``
entries. ``capacity`` is a hard limit on top: once it is reached, errors outside the range
are simply not recorded, which is exactly how an unvisited error is treated (no
constraint). Both are reported by :attr:`entries` and :attr:`dropped`.
"""

from __future__ import annotations

from bisect import bisect_left
import math

from edcc_ros.core.validation import non_negative


class ErrorEnergyMemory:
    """Energy as a function of the error, recorded at first visit (eqs. 3-5, 12)."""

    __slots__ = ('_up_keys', '_up_energy', '_down_keys', '_down_energy', 'resolution',
                 'capacity', 'dropped', 'last_revisit')

    def __init__(self, resolution: float = 0.0, capacity: int = 1_000_000) -> None:
        self.resolution = non_negative('memory resolution', resolution)
        if capacity < 1:
            raise ValueError(f'memory capacity must be >= 1, got {capacity!r}')
        self.capacity = int(capacity)
        self._up_keys: list[float] = []
        self._up_energy: list[float] = []
        self._down_keys: list[float] = []
        self._down_energy: list[float] = []
        self.dropped = 0
        self.last_revisit = False
        self.reset()

    def reset(self) -> None:
        """Clear the memory back to its initial state ``E_mem[0] = 0`` (eq. 12)."""
        self._up_keys.clear()
        self._up_energy.clear()
        self._down_keys.clear()
        self._down_energy.clear()
        self._up_keys.append(0.0)
        self._up_energy.append(0.0)
        self.dropped = 0
        self.last_revisit = False

    @property
    def entries(self) -> int:
        """Number of stored error-energy pairs."""
        return len(self._up_keys) + len(self._down_keys)

    @property
    def nbytes(self) -> int:
        """Approximate memory held by the entries (two 8-byte floats plus list slots each)."""
        return self.entries * (2 * 8 + 2 * 8 + 2 * 24)

    @property
    def lowest(self) -> float:
        """The smallest error recorded."""
        return -self._down_keys[-1] if self._down_keys else self._up_keys[0]

    @property
    def highest(self) -> float:
        """The largest error recorded."""
        return self._up_keys[-1]

    def record(self, error: float, energy: float) -> bool:
        """Record ``energy`` at ``error`` if the error is new (eq. 3).

        :returns: True if the pair was stored.
        """
        margin = 0.5 * self.resolution
        if error - self._up_keys[-1] > margin:
            if self.entries >= self.capacity:
                self.dropped += 1
                return False
            self._up_keys.append(error)
            self._up_energy.append(energy)
            return True
        if self.lowest - error > margin:
            if self.entries >= self.capacity:
                self.dropped += 1
                return False
            self._down_keys.append(-error)
            self._down_energy.append(energy)
            return True
        return False

    def lookup(self, error: float) -> float:
        """Interpolated memory energy at ``error`` (eq. 5), or NaN if it is not a revisit.

        An error is a revisit (eq. 4) when stored errors lie at or on both sides of it.
        NaN is returned rather than None so that the caller's arithmetic stays in floats.
        """
        up_keys = self._up_keys
        if error >= up_keys[0]:
            if error > up_keys[-1]:
                self.last_revisit = False
                return math.nan
            self.last_revisit = True
            return _interpolate(up_keys, self._up_energy, error)
        down_keys = self._down_keys
        neg = -error
        if not down_keys or neg > down_keys[-1]:
            self.last_revisit = False
            return math.nan
        self.last_revisit = True
        if neg <= down_keys[0]:
            # Between the lowest non-negative key and the highest negative one.
            e_hi, en_hi = up_keys[0], self._up_energy[0]
            e_lo, en_lo = -down_keys[0], self._down_energy[0]
            return en_lo + (error - e_lo) * (en_hi - en_lo) / (e_hi - e_lo)
        return _interpolate(down_keys, self._down_energy, neg)

    def slope(self, error: float) -> float:
        """dE_mem/de of the segment that eq. 5 interpolates in at ``error`` [N or N·m].

        0 where ``error`` is not a revisit or no segment exists (a single stored point).
        """
        up_keys, up_energy = self._up_keys, self._up_energy
        down_keys, down_energy = self._down_keys, self._down_energy
        if error >= up_keys[0]:
            if error > up_keys[-1]:
                return 0.0
            i = bisect_left(up_keys, error)
            if i == 0:
                if len(up_keys) > 1:
                    i = 1
                elif down_keys:
                    return (up_energy[0] - down_energy[0]) / (up_keys[0] + down_keys[0])
                else:
                    return 0.0
            return (up_energy[i] - up_energy[i - 1]) / (up_keys[i] - up_keys[i - 1])
        neg = -error
        if not down_keys or neg > down_keys[-1]:
            return 0.0
        if neg <= down_keys[0]:
            return (up_energy[0] - down_energy[0]) / (up_keys[0] + down_keys[0])
        i = bisect_left(down_keys, neg)
        # Keys stored negated: dE/de = -(dE/d(-e)).
        return -(down_energy[i] - down_energy[i - 1]) / (down_keys[i] - down_keys[i - 1])

    def points(self) -> tuple[list[float], list[float]]:
        """All stored (error, energy) pairs in ascending error order, for plots and tests."""
        keys = [-k for k in reversed(self._down_keys)] + list(self._up_keys)
        energy = list(reversed(self._down_energy)) + list(self._up_energy)
        return keys, energy


def _interpolate(keys: list[float], values: list[float], x: float) -> float:
    """Linear interpolation in ascending ``keys``; ``x`` must lie in [keys[0], keys[-1]]."""
    i = bisect_left(keys, x)
    if keys[i] == x:
        return values[i]
    k0 = keys[i - 1]
    v0 = values[i - 1]
    return v0 + (x - k0) * (values[i] - v0) / (keys[i] - k0)
