"""Cartesian virtual environments: walls, a sphere and a corner in task space.

An environment is a union of *faces*. Face i has a signed penetration ``p_i(x)`` (> 0 inside
the solid, defined outside too, so that the passivation can key a memory on it) and an
**inward** unit normal ``n_i = dp_i/dx``: the direction the user pushes to penetrate, as +q
is for the 1-DOF walls of :mod:`edcc_ros.core.environments`. Inside, the face renders the
spring-damper law along its normal,

    ``f_i = (K p_i + B dp_i/dt) n_i``  with  ``dp_i/dt = n_i . dx/dt``,

and the environment's force is ``f = sum_i f_i``. As everywhere in the package
(docs/conventions.md), ``f`` is the force *resisting* the device, ``f . dx/dt`` the power into
the controller; the device applies ``-f`` (in joint space ``-J^T f``). With one axis and
``n = +1`` a plane is exactly the 1-DOF ``spring_damper`` wall, ``p = q - surface``.

:meth:`CartesianEnvironment.evaluate` writes the force and the contact geometry the
passivation needs (each face's penetration, normal and normal force) into a preallocated
:class:`Contact`, so a per-sample loop allocates nothing.

**Adding an environment.** Subclass :class:`CartesianEnvironment`, give it a unique ``kind``,
``faces`` and ``PARAMETERS`` (name -> (default, description with unit)), implement
``configure``, ``geometry`` and ``potential``, and decorate it with :func:`register`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from typing import ClassVar, Mapping, Sequence

from edcc_ros.core.registry import Registry
from edcc_ros.core.validation import finite, non_negative, ParameterError

#: kind -> environment class, in registration order.
REGISTRY: Registry[str, type['CartesianEnvironment']] = Registry(
    'Cartesian environment', lambda cls: cls.kind)
#: Class decorator that makes a Cartesian environment available by its ``kind``.
register = REGISTRY.register


class Contact:
    """The output of one evaluation (preallocated; overwritten every sample).

    ``force``         f, the force resisting the device [N], length ``dim``
    ``depth``         p_i per face [m] (> 0 inside)
    ``normal``        n_i per face, inward unit normals (``dim`` each)
    ``normal_force``  K p_i + B dp_i/dt inside, 0 outside [N]; ``f = sum_i normal_force_i n_i``
    """

    __slots__ = ('dim', 'faces', 'force', 'depth', 'normal', 'normal_force')

    def __init__(self, dim: int, faces: int) -> None:
        self.dim = dim
        self.faces = faces
        self.force = [0.0] * dim
        self.depth = [0.0] * faces
        self.normal = [[0.0] * dim for _ in range(faces)]
        self.normal_force = [0.0] * faces

    @property
    def in_contact(self) -> bool:
        return any(p > 0.0 for p in self.depth)


class CartesianEnvironment(ABC):
    """A union of spring-damper faces in a task space of dimension ``dim`` (2 or 3)."""

    kind: ClassVar[str]
    faces: ClassVar[int]
    #: name -> (default, description with unit); all values are floats.
    PARAMETERS: ClassVar[Mapping[str, tuple[float, str]]]

    def __init__(self, dim: int = 3, **params: float) -> None:
        if dim not in (1, 2, 3):
            raise ParameterError(f'task-space dimension must be 1, 2 or 3, got {dim!r}')
        self.dim = dim
        self._known(params)
        self.params: dict[str, float] = {}
        self._apply({**{name: default for name, (default, _) in self.PARAMETERS.items()},
                     **params})

    def _known(self, params: Mapping[str, float]) -> None:
        """Refuse, in one line that lists the choices, a parameter this kind does not have."""
        unknown = set(params) - set(self.PARAMETERS)
        if unknown:
            raise ParameterError(f'unknown parameter(s) {sorted(unknown)} for Cartesian '
                                 f'environment {self.kind!r}; expected {sorted(self.PARAMETERS)}')

    def _apply(self, values: Mapping[str, float]) -> None:
        checked = {name: finite(f'{self.kind}.{name}', v) for name, v in values.items()}
        non_negative(f'{self.kind}.stiffness', checked['stiffness'])
        old = self.params
        self.params = checked
        try:
            self.configure(checked)
        except ValueError:
            self.params = old
            if old:
                self.configure(old)
            raise
        self.stiffness = checked['stiffness']
        self.damping = checked['damping']

    def update(self, **params: float) -> None:
        """Change parameters at run time; all or nothing, the old values stay on error."""
        self._known(params)
        self._apply({**self.params, **params})

    def new_contact(self) -> Contact:
        return Contact(self.dim, self.faces)

    def _vector(self, prefix: str, unit: bool) -> list[float]:
        """Parameters ``prefix_x``, ``_y``, ``_z`` as a ``dim`` vector (normalised if ``unit``)."""
        axes = ('x', 'y', 'z')
        for a in axes[self.dim:]:
            if self.params[f'{prefix}_{a}'] != 0.0:
                raise ParameterError(f'{self.kind}.{prefix}_{a} must be 0 in a '
                                     f'{self.dim}-D task space')
        v = [self.params[f'{prefix}_{a}'] for a in axes[:self.dim]]
        if unit:
            norm = math.sqrt(sum(c * c for c in v))
            if norm == 0.0:
                raise ParameterError(f'{self.kind}: {prefix} must not be the zero vector')
            v = [c / norm for c in v]
        return v

    @abstractmethod
    def configure(self, params: Mapping[str, float]) -> None:
        """Copy validated parameters into attributes (no dictionary lookups per sample)."""

    @abstractmethod
    def geometry(self, x: Sequence[float], contact: Contact) -> None:
        """Write every face's signed penetration and inward normal at ``x`` into ``contact``."""

    def evaluate(self, x: Sequence[float], v: Sequence[float], contact: Contact) -> Contact:
        """The force f [N] at ``x`` [m] moving at ``v`` [m/s], and the contact geometry."""
        self.geometry(x, contact)
        force = contact.force
        dim = self.dim
        for i in range(dim):
            force[i] = 0.0
        k, b = self.stiffness, self.damping
        for face in range(self.faces):
            p = contact.depth[face]
            n = contact.normal[face]
            if p <= 0.0:
                contact.normal_force[face] = 0.0
                continue
            rate = 0.0
            for i in range(dim):
                rate += n[i] * v[i]
            fn = k * p + b * rate
            contact.normal_force[face] = fn
            for i in range(dim):
                force[i] += fn * n[i]
        return contact

    def potential(self, x: Sequence[float]) -> float:
        """Energy stored by the springs at ``x`` [J]: ``sum_i K max(p_i, 0)^2 / 2``."""
        c = self.new_contact()
        self.geometry(x, c)
        return sum(0.5 * self.stiffness * max(p, 0.0) ** 2 for p in c.depth)

    def anchor(self, x: Sequence[float]) -> list[float]:
        """The surface point of the face nearest to ``x`` (``x - p n`` for that face)."""
        c = self.new_contact()
        self.geometry(x, c)
        face = max(range(self.faces), key=lambda i: c.depth[i])
        return [x[i] - c.depth[face] * c.normal[face][i] for i in range(self.dim)]


_LAW = {
    'stiffness': (18000.0, 'spring stiffness K along the normal [N/m]'),
    'damping': (0.0, 'damping B along the normal [N·s/m] (negative makes it active)'),
}


def _vector_params(prefix: str, default: tuple[float, float, float],
                   what: str) -> dict[str, tuple[float, str]]:
    return {f'{prefix}_{a}': (d, f'{what}, {a} component') for a, d in zip('xyz', default)}


@register
class PlaneWall(CartesianEnvironment):
    """The half-space ``n . x > offset``: ``p = n . x - offset`` along the unit normal n."""

    kind = 'plane'
    faces = 1
    PARAMETERS = {
        **_LAW,
        **_vector_params('normal', (1.0, 0.0, 0.0),
                         'inward normal (into the wall; normalised) [-]'),
        'offset': (0.1, 'surface position along the normal, n . x = offset [m]'),
    }

    def configure(self, params: Mapping[str, float]) -> None:
        self.normal = self._vector('normal', True)
        self.offset = params['offset']

    def geometry(self, x: Sequence[float], contact: Contact) -> None:
        n = self.normal
        p = -self.offset
        out = contact.normal[0]
        for i in range(self.dim):
            p += n[i] * x[i]
            out[i] = n[i]
        contact.depth[0] = p


@register
class Sphere(CartesianEnvironment):
    """A solid ball touched from outside: ``p = R - |x - c|``, ``n = (c - x) / |x - c|``."""

    kind = 'sphere'
    faces = 1
    PARAMETERS = {
        **_LAW,
        **_vector_params('center', (0.0, 0.0, 0.0), 'centre c [m]'),
        'radius': (0.05, 'radius R [m]'),
    }

    def configure(self, params: Mapping[str, float]) -> None:
        self.center = self._vector('center', False)
        if params['radius'] <= 0.0:
            raise ParameterError(f'sphere.radius must be > 0, got {params["radius"]!r}')
        self.radius = params['radius']

    def geometry(self, x: Sequence[float], contact: Contact) -> None:
        c = self.center
        out = contact.normal[0]
        r2 = 0.0
        for i in range(self.dim):
            d = c[i] - x[i]
            out[i] = d
            r2 += d * d
        r = math.sqrt(r2)
        if r == 0.0:
            # At the centre every direction is a normal; pick +x so the output stays finite.
            for i in range(self.dim):
                out[i] = 1.0 if i == 0 else 0.0
        else:
            for i in range(self.dim):
                out[i] /= r
        contact.depth[0] = self.radius - r


@register
class Corner(CartesianEnvironment):
    """Two walls meeting (the inside corner of a box): the union of two half-spaces
    ``n1 . x > offset1`` and ``n2 . x > offset2``, each a spring-damper face."""

    kind = 'corner'
    faces = 2
    PARAMETERS = {
        **_LAW,
        **_vector_params('normal1', (1.0, 0.0, 0.0), 'first wall inward normal [-]'),
        'offset1': (0.1, 'first wall surface, n1 . x = offset1 [m]'),
        **_vector_params('normal2', (0.0, 0.0, 1.0), 'second wall inward normal [-]'),
        'offset2': (0.1, 'second wall surface, n2 . x = offset2 [m]'),
    }

    def configure(self, params: Mapping[str, float]) -> None:
        self.normals = (self._vector('normal1', True), self._vector('normal2', True))
        self.offsets = (params['offset1'], params['offset2'])
        if abs(sum(a * b for a, b in zip(*self.normals))) > 1.0 - 1e-9:
            raise ParameterError('corner: the two normals must not be parallel')

    def geometry(self, x: Sequence[float], contact: Contact) -> None:
        for face in range(2):
            n = self.normals[face]
            out = contact.normal[face]
            p = -self.offsets[face]
            for i in range(self.dim):
                p += n[i] * x[i]
                out[i] = n[i]
            contact.depth[face] = p


def make_cartesian_environment(kind: str, dim: int = 3,
                               **params: float) -> CartesianEnvironment:
    """Build a registered Cartesian environment by ``kind``, with a clear error if unknown."""
    return REGISTRY.lookup(kind)(dim, **params)
