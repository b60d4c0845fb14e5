"""Plant models of a 1-DOF haptic device and the human (or gravity) that drives it.

All plants take the actuator effort ``tau`` (applied to the joint, positive in +q, as on every
ROS topic) held constant over one sample (zero-order hold) and advance by one sample.

* :class:`LinearPlant` is the paper's Section III device: a mass with optional viscous
  damping, pushed by a constant human force and, optionally, held by a hand modelled as a
  spring-damper to a moving set-point (the hand's mass adds to the device's). The system is
  linear time-invariant, so it is discretized *exactly* once (matrix exponential of the
  augmented system) and every step is a 2x2 affine map: no Euler error, whatever the
  stiffness. The only approximation is that the hand's set-point is sampled at the control
  rate, as a human's intent would be by any model of finite bandwidth.
* :class:`PendulumPlant` is the Section IV device: an inverted pendulum lever driven by
  gravity. Gravity makes it nonlinear, so it is integrated with classical RK4 at ``substeps``
  per sample (local error O(h^5), far below encoder resolution).

:class:`SimulatedDevice` (the device loop, :class:`edcc_ros.core.device.loop.DeviceLoop`,
re-exported here for its older callers) adds what a real device puts between the plant and the
controller: encoder quantization, actuator saturation, the backward-difference velocity
estimate and the timing of its commands.

**Adding a plant.** Subclass :class:`Plant` with a unique ``kind`` and a ``PARAMETERS`` table
(name -> (default, description with unit); ``sim_device`` declares them as its parameters),
take ``dt`` and those parameters (and ``position``) as keyword arguments, implement ``step``
and ``between``, and decorate it with :func:`register_plant`. Scenarios name it by ``kind``
(docs/extending.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from typing import Callable, ClassVar, Mapping, TypeVar

import numpy as np

# quantize and saturate: re-exported, the plant models' public helpers.
from edcc_ros.core.device.loop import (DeviceLoop, quantize as quantize,  # noqa: F401
                                       saturate as saturate)
from edcc_ros.core.validation import choice, finite, non_negative, ParameterError, positive

#: A hand set-point trajectory: time [s] -> (position [m or rad], velocity [m/s or rad/s]).
SetPoint = Callable[[float], tuple[float, float]]


def expm(matrix: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring of a Taylor series.

    Used once per plant at construction on a 3x3 matrix, where 20 terms after scaling the norm
    below 0.5 are accurate to rounding. Kept here rather than pulling in SciPy for one call.
    """
    a = np.asarray(matrix, dtype=float)
    norm = float(np.max(np.sum(np.abs(a), axis=1))) if a.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    a = a / (2.0 ** squarings)
    result = np.eye(a.shape[0])
    term = np.eye(a.shape[0])
    for i in range(1, 21):
        term = term @ a / i
        result = result + term
    for _ in range(squarings):
        result = result @ result
    return result


class Plant(ABC):
    """A 1-DOF plant: true position and velocity, advanced one sample at a time.

    Attributes
    ----------
    kind : str
        The name scenarios and ``sim_device``'s ``plant`` parameter select it by.
    PARAMETERS : Mapping[str, tuple[float, str]]
        Its physical parameters: name -> (default, description with unit), all floats.
    HAND : bool
        Whether it takes a hand set-point law (``setpoint``).
    """

    kind: ClassVar[str]
    PARAMETERS: ClassVar[Mapping[str, tuple[float, str]]]
    HAND: ClassVar[bool] = False
    position: float
    velocity: float
    time: float

    @abstractmethod
    def step(self, effort: float) -> None:
        """Advance one sample with ``effort`` [N or N·m] held on the joint."""

    @abstractmethod
    def between(self, effort: float, fraction: float) -> float:
        """True position at ``fraction`` (0..1) of the coming sample under ``effort``.

        Used only to draw continuous-time curves (the paper's stiffness profiles).
        """


#: kind -> plant class, in registration order.
REGISTRY: dict[str, type[Plant]] = {}

_P = TypeVar('_P', bound=Plant)


def register_plant(cls: type[_P]) -> type[_P]:
    """Class decorator that makes a plant available by its ``kind``."""
    if cls.kind in REGISTRY:
        raise ValueError(f'plant kind {cls.kind!r} registered twice')
    REGISTRY[cls.kind] = cls
    return cls


def make_plant(kind: str, dt: float, setpoint: SetPoint | None = None,
               **params: float) -> Plant:
    """Build a registered plant by ``kind``, raising a clear error if unknown.

    :param params: its ``PARAMETERS`` (missing ones take their defaults) and ``position``.
    :param setpoint: the hand's set-point law, for a plant with ``HAND``.
    """
    cls = REGISTRY[choice('plant', kind, tuple(REGISTRY))]
    unknown = set(params) - set(cls.PARAMETERS) - {'position'}
    if unknown:
        raise ParameterError(f'unknown parameter(s) {sorted(unknown)} for plant {kind!r}; '
                             f'expected {sorted(cls.PARAMETERS)} or position')
    values = {name: default for name, (default, _) in cls.PARAMETERS.items()}
    values.update(params)
    factory: Callable[..., Plant] = cls
    if cls.HAND:
        return factory(dt, setpoint=setpoint, **values)
    if setpoint is not None:
        raise ParameterError(f'plant {kind!r} takes no hand set-point')
    return factory(dt, **values)


@register_plant
class LinearPlant(Plant):
    """``M q'' = tau + F_h - b q' - k_h (q - r) - b_h (q' - r')``, integrated exactly.

    :param dt: sample time [s].
    :param mass: device mass (plus hand mass, if any) [kg or kg·m^2].
    :param damping: physical viscous damping of the device [N·s/m or N·m·s/rad].
    :param human_force: constant human force F_h [N or N·m], +q into the wall.
    :param hand_stiffness: hand spring k_h to the set-point [N/m]; 0 for no hand.
    :param hand_damping: hand damper b_h [N·s/m].
    :param setpoint: hand set-point r(t), r'(t); required when k_h or b_h is nonzero.
    :param position: initial position [m or rad]; the device starts at rest.
    """

    kind = 'linear'
    PARAMETERS = {
        'mass': (0.1, 'device (+ hand) mass [kg]'),
        'damping': (0.0, 'physical viscous damping [N·s/m or N·m·s/rad]'),
        'human_force': (0.0, 'constant human force, +q [N]'),
        'hand_stiffness': (0.0, 'hand spring to the set-point [N/m]'),
        'hand_damping': (0.0, 'hand damper [N·s/m]'),
    }
    HAND = True

    def __init__(self, dt: float, mass: float, damping: float = 0.0, human_force: float = 0.0,
                 hand_stiffness: float = 0.0, hand_damping: float = 0.0,
                 setpoint: SetPoint | None = None, position: float = 0.0,
                 velocity: float = 0.0) -> None:
        self.dt = positive('dt', dt)
        self.mass = positive('mass', mass)
        self.damping = non_negative('damping', damping)
        self.human_force = finite('human_force', human_force)
        self.hand_stiffness = non_negative('hand_stiffness', hand_stiffness)
        self.hand_damping = non_negative('hand_damping', hand_damping)
        if (self.hand_stiffness or self.hand_damping) and setpoint is None:
            raise ParameterError('a hand (hand_stiffness or hand_damping > 0) needs a setpoint')
        self.setpoint = setpoint
        self.position = finite('position', position)
        self.velocity = finite('velocity', velocity)
        self.time = 0.0
        self._phi, self._gamma = self._discretize(self.dt)
        self._fine: dict[float, tuple[tuple[float, ...], tuple[float, float]]] = {}

    def _discretize(self, h: float) -> tuple[tuple[float, ...], tuple[float, float]]:
        m = self.mass
        aug = np.zeros((3, 3))
        aug[0, 1] = 1.0
        aug[1, 0] = -self.hand_stiffness / m
        aug[1, 1] = -(self.damping + self.hand_damping) / m
        aug[1, 2] = 1.0 / m
        e = expm(aug * h)
        phi = (float(e[0, 0]), float(e[0, 1]), float(e[1, 0]), float(e[1, 1]))
        return phi, (float(e[0, 2]), float(e[1, 2]))

    def _input(self, effort: float) -> float:
        u = effort + self.human_force
        if self.setpoint is not None:
            r, rd = self.setpoint(self.time)
            u += self.hand_stiffness * r + self.hand_damping * rd
        return u

    def step(self, effort: float) -> None:
        u = self._input(effort)
        p00, p01, p10, p11 = self._phi
        g0, g1 = self._gamma
        q, v = self.position, self.velocity
        self.position = p00 * q + p01 * v + g0 * u
        self.velocity = p10 * q + p11 * v + g1 * u
        self.time += self.dt

    def between(self, effort: float, fraction: float) -> float:
        if fraction not in self._fine:
            self._fine[fraction] = self._discretize(self.dt * fraction)
        (p00, p01, _, _), (g0, _) = self._fine[fraction]
        return p00 * self.position + p01 * self.velocity + g0 * self._input(effort)


@register_plant
class PendulumPlant(Plant):
    """Inverted pendulum lever: ``J q'' = m g l sin(q) - b q' + tau``, RK4 at ``substeps``.

    ``q = 0`` is upright; gravity pulls the lever towards +q, into a wall placed at +q.

    :param inertia: lever inertia about the joint J [kg·m^2].
    :param gravity_torque: m g l, the gravity torque when horizontal [N·m].
    :param damping: joint viscous friction b [N·m·s/rad].
    :param position: initial angle [rad]; the lever starts at rest.
    """

    kind = 'pendulum'
    PARAMETERS = {
        'inertia': (0.1, 'pendulum inertia [kg·m^2]'),
        'gravity_torque': (0.0, 'pendulum m g l [N·m]'),
        'damping': (0.0, 'physical viscous damping [N·s/m or N·m·s/rad]'),
    }

    def __init__(self, dt: float, inertia: float, gravity_torque: float,
                 damping: float = 0.0, position: float = 0.05, substeps: int = 10) -> None:
        self.dt = positive('dt', dt)
        self.inertia = positive('inertia', inertia)
        self.gravity_torque = non_negative('gravity_torque', gravity_torque)
        self.damping = non_negative('damping', damping)
        if substeps < 1:
            raise ParameterError(f'substeps must be >= 1, got {substeps!r}')
        self.substeps = int(substeps)
        self.position = finite('position', position)
        self.velocity = 0.0
        self.time = 0.0

    def _accel(self, q: float, v: float, effort: float) -> float:
        return (self.gravity_torque * math.sin(q) - self.damping * v + effort) / self.inertia

    def _advance(self, q: float, v: float, effort: float, h: float, n: int) -> tuple[float, float]:
        acc = self._accel
        for _ in range(n):
            a1 = acc(q, v, effort)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = acc(q2, v2, effort)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = acc(q3, v3, effort)
            q4, v4 = q + h * v3, v + h * a3
            a4 = acc(q4, v4, effort)
            q += h / 6.0 * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return q, v

    def step(self, effort: float) -> None:
        self.position, self.velocity = self._advance(
            self.position, self.velocity, effort, self.dt / self.substeps, self.substeps)
        self.time += self.dt

    def between(self, effort: float, fraction: float) -> float:
        n = max(1, int(round(self.substeps * fraction)))
        q, _ = self._advance(self.position, self.velocity, effort, self.dt * fraction / n, n)
        return q


def encoder_resolution(pulses_per_rev: float, decoding: int = 4,
                       transmission: float = 1.0) -> float:
    """Joint-side resolution [rad] of a motor encoder behind a transmission."""
    positive('pulses_per_rev', pulses_per_rev)
    if decoding not in (1, 2, 4):
        raise ParameterError(f'decoding must be 1, 2 or 4, got {decoding!r}')
    positive('transmission', transmission)
    return 2.0 * math.pi / (pulses_per_rev * decoding * transmission)


#: The simulated device is the device loop (one implementation of a device's timing).
SimulatedDevice = DeviceLoop
