"""Virtual environments: the underlying controller f_c that EDCC and TDPA passivate.

Every environment here is a one-sided wall that occupies ``q > surface``. Its law is a
function of the penetration ``p = q - surface`` (and its rate), and it is zero outside the
wall. The paper writes eq. 14 with ``e = x* - x`` and "e > 0"; read literally that puts the
walls on the wrong side, so we read "e > 0" there as "penetration > 0" (CONVENTIONS.md).

``force`` returns the force with which the wall resists the device (positive pushes the
device back out, in -q); the actuator applies ``tau = -f``.

**Adding an environment.** Subclass :class:`Environment`, give it a unique ``kind`` and a
``PARAMETERS`` table (name -> (default, description with unit)), implement ``law`` and
``potential``, and decorate it with :func:`register`. Nodes, scenarios and the sweep find it
by ``kind``; its parameters become ROS parameters of the ``virtual_environment`` node.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from typing import ClassVar, Mapping, TypeVar

from edcc_ros.core.validation import finite, non_negative

REGISTRY: dict[str, type['Environment']] = {}

_E = TypeVar('_E', bound='Environment')


def register(cls: type[_E]) -> type[_E]:
    """Class decorator that makes an environment available by its ``kind``."""
    if cls.kind in REGISTRY:
        raise ValueError(f'environment kind {cls.kind!r} registered twice')
    REGISTRY[cls.kind] = cls
    return cls


class Environment(ABC):
    """A wall at ``surface`` with a penetration law."""

    kind: ClassVar[str]
    #: name -> (default, description with unit); all values are floats.
    PARAMETERS: ClassVar[Mapping[str, tuple[float, str]]]

    def __init__(self, surface: float = 0.1, **params: float) -> None:
        self.surface = finite('surface', surface)
        unknown = set(params) - set(self.PARAMETERS)
        if unknown:
            raise ValueError(f'unknown parameter(s) {sorted(unknown)} for environment '
                             f'{self.kind!r}; expected {sorted(self.PARAMETERS)}')
        values = {name: default for name, (default, _) in self.PARAMETERS.items()}
        values.update(params)
        self.params: dict[str, float] = {}
        for name, value in values.items():
            self.params[name] = finite(f'{self.kind}.{name}', value)
        self.validate(self.params)
        self.configure(self.params)

    def validate(self, params: Mapping[str, float]) -> None:
        """Raise ValueError naming a bad value; default: none may be negative."""
        for name, value in params.items():
            non_negative(f'{self.kind}.{name}', value)

    @abstractmethod
    def configure(self, params: Mapping[str, float]) -> None:
        """Copy validated parameters into attributes (no dictionary lookups per sample)."""

    def update(self, **params: float) -> None:
        """Change parameters at run time; all or nothing, the old values stay on error."""
        unknown = set(params) - set(self.PARAMETERS)
        if unknown:
            raise ValueError(f'unknown parameter(s) {sorted(unknown)} for {self.kind!r}')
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
        """Energy stored by the conservative part of the law at ``penetration`` [J]."""


@register
class SpringDamperWall(Environment):
    """``f = K p + B dp/dt`` inside the wall (the paper's Section III-A/B walls)."""

    kind = 'spring_damper'
    PARAMETERS = {
        'stiffness': (18000.0, 'wall stiffness K [N/m or N·m/rad]'),
        'damping': (0.0, 'wall damping B [N·s/m or N·m·s/rad]'),
    }

    def configure(self, params: Mapping[str, float]) -> None:
        self.stiffness = params['stiffness']
        self.damping = params['damping']

    def validate(self, params: Mapping[str, float]) -> None:
        # Damping may be negative on purpose: it makes the wall active (stability studies).
        non_negative('spring_damper.stiffness', params['stiffness'])

    def law(self, penetration: float, rate: float) -> float:
        return self.stiffness * penetration + self.damping * rate

    def potential(self, penetration: float) -> float:
        p = max(penetration, 0.0)
        return 0.5 * self.stiffness * p * p


@register
class CubicWall(Environment):
    """``f = c p^3`` (eq. 14b, c = 80000 N/m^3)."""

    kind = 'cubic'
    PARAMETERS = {'coefficient': (80000.0, 'cubic coefficient c [N/m^3]')}

    def configure(self, params: Mapping[str, float]) -> None:
        self.coefficient = params['coefficient']

    def law(self, penetration: float, rate: float) -> float:
        return self.coefficient * penetration * penetration * penetration

    def potential(self, penetration: float) -> float:
        p = max(penetration, 0.0)
        return 0.25 * self.coefficient * p ** 4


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

    def configure(self, params: Mapping[str, float]) -> None:
        self.gain = params['gain']
        self.wavenumber = params['wavenumber']

    def validate(self, params: Mapping[str, float]) -> None:
        non_negative('sinusoid.gain', params['gain'])
        if params['wavenumber'] <= 0.0:
            raise ValueError(f'sinusoid.wavenumber must be > 0, got {params["wavenumber"]!r}')

    def law(self, penetration: float, rate: float) -> float:
        return self.gain * penetration * math.sin(self.wavenumber * penetration)

    def potential(self, penetration: float) -> float:
        p = max(penetration, 0.0)
        w = self.wavenumber
        return self.gain * (math.sin(w * p) / (w * w) - p * math.cos(w * p) / w)


def make_environment(kind: str, surface: float = 0.1, **params: float) -> Environment:
    """Build a registered environment by ``kind``, raising a clear error if unknown."""
    try:
        cls = REGISTRY[kind]
    except KeyError:
        raise ValueError(f'unknown environment {kind!r}; expected one of '
                         f'{", ".join(sorted(REGISTRY))}') from None
    return cls(surface, **params)
