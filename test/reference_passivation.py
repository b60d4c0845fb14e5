"""FROZEN COPY, for test/test_device_aware.py only: edcc_ros/core/passivation.py as it was
before the device-aware rules (commit 5669074). The bit-identity test compares the package's
controller at encoder_resolution = 0 with this one; do not edit it to make that test pass.

Behaviour frozen, prose not: the docstring of edcc_ros/core/passivation.py describes it (less
the device-aware rules and the method registry), and only formatting changed since that commit.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from edcc_ros.core.memory import ErrorEnergyMemory
from edcc_ros.core.observer import EnergyObserver
from edcc_ros.core.validation import choice, non_negative, positive, positive_or_inf

METHODS = ('none', 'tdpa', 'edcc')
VARIANTS = ('dissipative', 'strict', 'passive')
#: What a device applies over the interval of a sample the controller did not answer.
UNANSWERED = ('hold', 'zero')
#: How the motion over the prediction horizon is extrapolated.
PREDICTIONS = ('velocity', 'acceleration')


@dataclass(frozen=True)
class Guards:
    """Limits that keep eq. 10 bounded near zero velocity.

    :param velocity_threshold: below this speed [m/s or rad/s] no passivation force is applied.
    :param max_force: cap on ``|f_d|`` [N or N·m]; ``inf`` disables the cap.
    """

    velocity_threshold: float = 1e-4
    max_force: float = math.inf

    def __post_init__(self) -> None:
        non_negative('velocity_threshold', self.velocity_threshold)
        positive_or_inf('max_force', self.max_force)


class Passivator:
    """The per-sample passivation controller (eqs. 1, 3-10, 12, 13).

    Public attributes after each :meth:`step` (read them, do not write them):

    ``energy``                 E[k], energy absorbed by the controller [J]
    ``reference_energy``       the reference the prediction was compared with [J], NaN if none
    ``predicted_energy``       E_pred[k] (eq. 8b) [J]
    ``passivation_force``      f_d[k] [N or N·m]
    ``revisit``                whether e_pred was a revisit (eq. 4)
    ``velocity_guard_count``   samples where a violation was ignored below the threshold
    ``force_guard_count``      samples where f_d was capped at ``max_force``
    ``switch_limit_count``     samples where a method switch's force step was limited
    ``passivation_count``      samples with f_d != 0
    """

    __slots__ = ('dt', 'method', 'variant', 'guards', 'observer', 'memory', 'energy',
                 'reference_energy', 'predicted_energy', 'passivation_force', 'revisit',
                 'velocity_guard_count', 'force_guard_count', 'switch_limit_count',
                 'passivation_count', 'steps', '_switch_pending', '_mode', 'command_delay',
                 '_in_flight', '_slot', 'unanswered', '_answered', 'max_effort',
                 'prediction', '_x1', '_x2', '_seen', 'acceleration', '_accelerating')

    def __init__(self, dt: float, method: str = 'edcc', variant: str = 'dissipative',
                 guards: Guards | None = None, memory_resolution: float = 0.0,
                 memory_capacity: int = 1_000_000, command_delay: int = 0,
                 unanswered: str = 'hold', max_effort: float = math.inf,
                 prediction: str = 'velocity') -> None:
        self.dt = positive('time step dt', dt)
        self.prediction = choice('prediction', prediction, PREDICTIONS)
        self._accelerating = self.prediction == 'acceleration'
        self.max_effort = positive_or_inf('max_effort', max_effort)
        self.unanswered = choice('unanswered', unanswered, UNANSWERED)
        if not 0 <= command_delay <= 100:
            raise ValueError(f'command_delay must be 0..100 samples, got {command_delay!r}')
        self.command_delay = int(command_delay)
        # Forces sent but not yet acting (a ring buffer: no allocation per sample).
        self._in_flight = [0.0] * self.command_delay
        self._slot = 0
        self.guards = guards if guards is not None else Guards()
        self.observer = EnergyObserver()
        self.memory = ErrorEnergyMemory(memory_resolution, memory_capacity)
        self.method = choice('method', method, METHODS)
        self.variant = choice('variant', variant, VARIANTS)
        self._mode = _mode_of(self.method, self.variant)
        self._switch_pending = False
        self.reset()

    def reset(self) -> None:
        """Forget the energy and the memory, and zero every counter."""
        self.observer.reset()
        self.memory.reset()
        self.energy = 0.0
        self.reference_energy = math.nan
        self.predicted_energy = 0.0
        self.passivation_force = 0.0
        self.revisit = False
        self.velocity_guard_count = self.force_guard_count = 0
        self.switch_limit_count = self.passivation_count = 0
        self.steps = 0
        self._switch_pending = False
        for i in range(self.command_delay):
            self._in_flight[i] = 0.0
        self._slot = 0
        self._answered = True
        self._x1 = self._x2 = 0.0
        self._seen = 0
        self.acceleration = 0.0

    def set_method(self, method: str, variant: str | None = None) -> None:
        """Switch method (and variant) from the next sample on.

        The observer and the memory are kept: they describe the interaction, not the method.
        On the first sample after a switch, ``f_d`` may differ from the previous sample's by at
        most ``guards.max_force``, so the switch itself never makes a larger force step.
        """
        method = choice('method', method, METHODS)
        variant = choice('variant', variant if variant is not None else self.variant, VARIANTS)
        if (method, variant) != (self.method, self.variant):
            self.method, self.variant = method, variant
            self._mode = _mode_of(method, variant)
            self._switch_pending = True

    def set_guards(self, guards: Guards) -> None:
        """Replace the guards from the next sample on."""
        self.guards = guards

    def step(self, position: float, velocity: float, surface: float, fc: float,
             applied_force_prev: float) -> float:
        """Observe sample k and compute its controller force: :meth:`observe`, then
        :meth:`control`.

        :param position: sampled coordinate x[k] [m or rad].
        :param velocity: its estimate dx/dt[k] [m/s or rad/s] (the one the device reports).
        :param surface: the equilibrium x*[k] of the controller (wall surface) [m or rad]; the
            error is e = x* - x (eq. 2) and de/dt = -dx/dt.
        :param fc: the underlying controller's force f_c[k] [N or N·m].
        :param applied_force_prev: the force actually applied over [k-1, k], after
            saturation and delay [N or N·m]; it feeds the observer (eq. 1).
        :returns: f[k] = f_c[k] + f_d[k], the force to apply (the actuator applies -f).
        """
        self.observe(position, applied_force_prev)
        return self.control(position, velocity, surface, fc)

    def observe(self, position: float, applied_force_prev: float) -> float:
        """Eq. 1 for sample k alone: add the work of the force applied over [k-1, k].

        A real-time node calls this for *every* sample the device reports, even one it has
        no time to answer, so the energy stays the exact work of the applied force.

        :returns: E[k] [J].
        """
        self.energy = self.observer.update(position, applied_force_prev)
        if self._accelerating:
            if self._seen >= 2:
                self.acceleration = (position - 2.0 * self._x1 + self._x2) / (self.dt * self.dt)
            else:
                self._seen += 1
            self._x2, self._x1 = self._x1, position
        delay = self.command_delay
        if delay:
            if not self._answered:
                # The previous sample got no answer: its slot acts anyway, with zero or the
                # force held before it.
                slot = self._slot
                self._in_flight[slot] = (0.0 if self.unanswered == 'zero'
                                         else self._in_flight[(slot - 1) % delay])
                self._slot = (slot + 1) % delay
            self._answered = False
        return self.energy

    def control(self, position: float, velocity: float, surface: float, fc: float) -> float:
        """Eqs. 3-10 for the last observed sample: record, predict, and add f_d.

        :returns: f[k] = f_c[k] + f_d[k].
        """
        if not (math.isfinite(velocity) and math.isfinite(surface) and math.isfinite(fc)):
            raise ValueError(f'passivation input must be finite: velocity={velocity!r}, '
                             f'surface={surface!r}, fc={fc!r}')
        dt = self.dt
        limit = self.max_effort
        if fc > limit:
            fc = limit
        elif fc < -limit:
            fc = -limit
        energy = self.energy
        error = surface - position
        memory = self.memory
        memory.record(error, energy)
        power_dt = velocity * dt
        delay = self.command_delay
        if self._accelerating:
            a_dt = self.acceleration * dt
            in_flight = self._in_flight
            slot = self._slot
            travel = 0.0
            e_pred_energy = energy
            for j in range(delay):
                dx = dt * (velocity + a_dt * (j + 1))
                e_pred_energy += in_flight[(slot + j) % delay] * dx
                travel += dx
            power_dt = dt * (velocity + a_dt * (delay + 1))
            e_pred = error - travel - power_dt
            e_pred_energy += fc * power_dt
        elif delay:
            e_pred = error - (delay + 1) * power_dt
            e_pred_energy = energy + (sum(self._in_flight) + fc) * power_dt
        else:
            e_pred = error - power_dt
            e_pred_energy = energy + fc * power_dt
        mode = self._mode
        if mode == _TDPA:
            ref = 0.0
            violated = e_pred_energy < 0.0
        else:
            ref = memory.lookup(e_pred)
            if mode == _EDCC_PASSIVE:
                ref = max(ref, 0.0) if memory.last_revisit else 0.0
                violated = e_pred_energy < ref
            elif mode == _EDCC_STRICT:
                violated = memory.last_revisit and e_pred_energy != ref
            elif mode == _EDCC:
                violated = memory.last_revisit and e_pred_energy < ref
            else:
                violated = False
        fd = 0.0
        if violated:
            guards = self.guards
            if abs(power_dt) < guards.velocity_threshold * dt:
                self.velocity_guard_count += 1
            else:
                fd = -(e_pred_energy - ref) / power_dt
                cap = guards.max_force
                if fd > cap:
                    fd = cap
                    self.force_guard_count += 1
                elif fd < -cap:
                    fd = -cap
                    self.force_guard_count += 1
        if self._switch_pending:
            self._switch_pending = False
            lo = self.passivation_force - self.guards.max_force
            hi = self.passivation_force + self.guards.max_force
            if fd < lo or fd > hi:
                fd = lo if fd < lo else hi
                self.switch_limit_count += 1
        if fd != 0.0:
            self.passivation_count += 1
        self.predicted_energy = e_pred_energy
        self.reference_energy = ref
        self.revisit = memory.last_revisit
        self.passivation_force = fd
        self.steps += 1
        f = fc + fd
        if f > limit:
            f = limit
        elif f < -limit:
            f = -limit
        if delay:
            self._in_flight[self._slot] = f
            self._slot = (self._slot + 1) % delay
            self._answered = True
        return f


_NONE, _TDPA, _EDCC, _EDCC_STRICT, _EDCC_PASSIVE = range(5)


def _mode_of(method: str, variant: str) -> int:
    if method == 'none':
        return _NONE
    if method == 'tdpa':
        return _TDPA
    return {'dissipative': _EDCC, 'strict': _EDCC_STRICT, 'passive': _EDCC_PASSIVE}[variant]
