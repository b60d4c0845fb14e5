"""Virtual environments: the underlying controller f_c that EDCC and TDPA passivate.

Every environment here is a one-sided wall that occupies ``q > surface``. Its law is a
function of the penetration ``p = q - surface`` (and its rate), and it is zero outside the
wall. The paper writes eq. 14 with ``e = x* - x`` and "e > 0"; read literally that puts the
walls on the wrong side, so we read "e > 0" there as "penetration > 0" (docs/conventions.md).

``force`` returns the force with which the wall resists the device (positive pushes the
device back out, in -q); the actuator applies ``tau = -f``.

**Adding an environment.** Subclass :class:`Environment`, give it a unique ``kind`` and a
``PARAMETERS`` table (name -> (default, description with unit)), declare each parameter as a
float attribute, implement ``law`` and ``potential``, and decorate it with :func:`register`.
Nodes, scenarios and the sweep find it by ``kind``; its parameters become ROS parameters of
the ``virtual_environment`` node (docs/extending.md).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from typing import ClassVar, Mapping, TypeVar

from edcc_ros.core.validation import finite, non_negative, ParameterError, positive

REGISTRY: dict[str, type['Environment']] = {}

_E = TypeVar('_E', bound='Environment')


def register(cls: type[_E]) -> type[_E]:
    """Class decorator that makes an environment available by its ``kind``."""
    if cls.kind in REGISTRY:
        raise ValueError(f'environment kind {cls.kind!r} registered twice')
    REGISTRY[cls.kind] = cls
    return cls


class Environment(ABC):
    """A wall at ``surface`` with a penetration law.

    Attributes
    ----------
    kind : str
        The name nodes, scenarios and the sweep select it by.
    PARAMETERS : Mapping[str, tuple[float, str]]
        name -> (default, description with unit); all values are floats, copied into the
        attribute of the same name (no dictionary lookup per sample).
    SIGNED : tuple[str, ...]
        Parameters that may be negative; every other one must be >= 0.
    POSITIVE : tuple[str, ...]
        Parameters that must be > 0.
    """

    kind: ClassVar[str]
    PARAMETERS: ClassVar[Mapping[str, tuple[float, str]]]
    SIGNED: ClassVar[tuple[str, ...]] = ()
    POSITIVE: ClassVar[tuple[str, ...]] = ()

    def __init__(self, surface: float = 0.1, **params: float) -> None:
        self.surface = finite('surface', surface)
        unknown = set(params) - set(self.PARAMETERS)
        if unknown:
            raise ParameterError(f'unknown parameter(s) {sorted(unknown)} for environment '
                                 f'{self.kind!r}; expected {sorted(self.PARAMETERS)}')
        values = {name: default for name, (default, _) in self.PARAMETERS.items()}
        values.update(params)
        self.params: dict[str, float] = {}
        for name, value in values.items():
            self.params[name] = finite(f'{self.kind}.{name}', value)
        self.validate(self.params)
        self.configure(self.params)

    def validate(self, params: Mapping[str, float]) -> None:
        """Raise ParameterError naming a bad value (``SIGNED`` and ``POSITIVE``)."""
        for name, value in params.items():
            if name in self.POSITIVE:
                positive(f'{self.kind}.{name}', value)
            elif name not in self.SIGNED:
                non_negative(f'{self.kind}.{name}', value)

    def configure(self, params: Mapping[str, float]) -> None:
        """Copy validated parameters into attributes (no dictionary lookups per sample)."""
        for name, value in params.items():
            setattr(self, name, value)

    def update(self, **params: float) -> None:
        """Change parameters at run time; all or nothing, the old values stay on error."""
        unknown = set(params) - set(self.PARAMETERS)
        if unknown:
            raise ParameterError(f'unknown parameter(s) {sorted(unknown)} for {self.kind!r}')
        merged = dict(self.params)
        for name, value in params.items():
            merged[name] = finite(f'{self.kind}.{name}', value)
        self.validate(merged)
        self.params = merged
        self.configure(merged)

    def force(self, position: float, velocity: float) -> float:
        """f_c at ``position`` [m or rad] moving at ``velocity``; zero outside the wall."""
        p = position - self.surface
        if p <= 0.0:
            return 0.0
        return self.law(p, velocity)

    @abstractmethod
    def law(self, penetration: float, rate: float) -> float:
        """The force inside the wall (``penetration`` > 0)."""

    @abstractmethod
    def potential(self, penetration: float) -> float:
        """Energy stored by the conservative part of the law at ``penetration`` > 0 [J]."""

    def stored_energy(self, position: float) -> float:
        """:meth:`potential` at ``position`` [m or rad]; zero outside the wall."""
        p = position - self.surface
        if p <= 0.0:
            return 0.0
        return self.potential(p)


@register
class SpringDamperWall(Environment):
    """``f = K p + B dp/dt`` inside the wall (the paper's Section III-A/B walls)."""

    kind = 'spring_damper'
    PARAMETERS = {
        'stiffness': (18000.0, 'wall stiffness K [N/m or N·m/rad]'),
        'damping': (0.0, 'wall damping B [N·s/m or N·m·s/rad]'),
    }
    # Damping may be negative on purpose: it makes the wall active (stability studies).
    SIGNED = ('damping',)
    stiffness: float
    damping: float

    def law(self, penetration: float, rate: float) -> float:
        return self.stiffness * penetration + self.damping * rate

    def potential(self, penetration: float) -> float:
        return 0.5 * self.stiffness * penetration * penetration


@register
class CubicWall(Environment):
    """``f = c p^3`` (eq. 14b, c = 80000 N/m^3)."""

    kind = 'cubic'
    PARAMETERS = {'coefficient': (80000.0, 'cubic coefficient c [N/m^3]')}
    coefficient: float

    def law(self, penetration: float, rate: float) -> float:
        return self.coefficient * penetration * penetration * penetration

    def potential(self, penetration: float) -> float:
        return 0.25 * self.coefficient * penetration ** 4


@register
class SinusoidWall(Environment):
    """``f = a p sin(w p)`` (eq. 14c, a = 800 N/m, w = 200 1/m).

    Its potential has negative minima, so rendering it faithfully requires an active
    controller: TDPA cannot, EDCC can (paper Section III-C).
    """

    kind = 'sinusoid'
    PARAMETERS = {
        'gain': (800.0, 'gain a [N/m]'),
        'wavenumber': (200.0, 'spatial frequency w [1/m]'),
    }
    POSITIVE = ('wavenumber',)
    gain: float
    wavenumber: float

    def law(self, penetration: float, rate: float) -> float:
        return self.gain * penetration * math.sin(self.wavenumber * penetration)

    def potential(self, penetration: float) -> float:
        w, p = self.wavenumber, penetration
        return self.gain * (math.sin(w * p) / (w * w) - p * math.cos(w * p) / w)


def make_environment(kind: str, surface: float = 0.1, **params: float) -> Environment:
    """Build a registered environment by ``kind``, raising a clear error if unknown."""
    try:
        cls = REGISTRY[kind]
    except KeyError:
        raise ParameterError(f'unknown environment {kind!r}; expected one of '
                             f'{", ".join(sorted(REGISTRY))}') from None
    return cls(surface, **params)
