"""N-DOF scenarios: a hand that presses into a Cartesian environment and slides along it.

The hand is the 1-DOF scenarios' hand (:mod:`edcc_ros.core.scenarios`, ``prolonged``) in task
space: a spring and damper to a moving set-point. Its set-point (:class:`HandPath`) runs
through smooth segments, each a line or an arc with a half-sine velocity profile (zero at
every waypoint, continuous everywhere): approach and press the set-point into the surface,
hold, slide (or circle) along the surface, hold, release.

The closed loop :func:`simulate_nd` runs the 1-DOF loop's one-sample order
(:mod:`edcc_ros.core.simulation`) in N DOF:

1. the device samples its encoders: q[k] and the backward-difference velocity qd[k];
2. the environment computes its task-space force at ``x = fk(q)``, ``dx/dt = J qd``, and the
   contact geometry; ``f_c = J^T f`` and each face's ``g_i = J^T n_i``;
3. the passivation observes E[k] with the joint forces applied over [k-1, k] and returns f[k];
4. the device applies ``tau[k] = -f[k]`` (saturated per joint) and advances one sample.

The scenarios' settings are the paper's (docs/conventions.md, Section III set-up): 1 kHz, an
18 kN/m wall, a 0.1 kg device (plus 0.1 kg of hand); the hand damps 2 N·s/m, far less than the
``K dt / 2 = 9 N·s/m`` a sampled 18 kN/m spring needs to stay passive, so without passivation
the pressed contact is unstable. The actuators' limits (100 N, 20 N·m) and the hand's damper
bound that instability to a limit cycle; :func:`stiff_settings` removes both, so that without
passivation it diverges (docs/multidof.md, "The stiff settings").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import math
import random
from typing import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from edcc_ros.core.device.conversion import conversion_for, JointConversion
from edcc_ros.core.cartesian import CartesianEnvironment, make_cartesian_environment
from edcc_ros.core.kinematics import (CartesianKinematics, PlanarArm2, solve_transpose, times,
                                      transpose_times)
from edcc_ros.core.multidof import MultiDofPassivator, NDOF_REGISTRY, NdGuards
from edcc_ros.core.multidof_plants import (cartesian_device, Hand, MultiDofDevice,
                                           planar_arm_device)
from edcc_ros.core.registry import Registry
from edcc_ros.core.validation import ParameterError

Vector = tuple[float, ...]
#: A per-sample record (rows are samples).
Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Segment:
    """One piece of a hand path, from ``t0`` to ``t1`` [s].

    ``line``: from ``start`` to ``end``. ``arc``: from ``start`` about the axis ``axis``
    (unit vector, right-handed) through ``center`` by ``angle`` [rad]; ``end`` is ignored.
    """

    t0: float
    t1: float
    kind: str
    start: Vector
    end: Vector = ()
    center: Vector = ()
    axis: Vector = ()
    angle: float = 0.0


def _rotate(v: Sequence[float], axis: Sequence[float], angle: float) -> list[float]:
    """Rodrigues: ``v`` rotated about the unit ``axis`` by ``angle`` (2-D: about +z)."""
    if len(v) == 2:
        c, s = math.cos(angle), math.sin(angle)
        return [c * v[0] - s * v[1], s * v[0] + c * v[1]]
    k = axis
    c, s = math.cos(angle), math.sin(angle)
    kv = k[0] * v[0] + k[1] * v[1] + k[2] * v[2]
    cross = (k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0])
    return [v[i] * c + cross[i] * s + k[i] * kv * (1.0 - c) for i in range(3)]


class HandPath:
    """A piecewise set-point r(t), r'(t) through :class:`Segment` s; held before the first
    and after the last."""

    def __init__(self, segments: Sequence[Segment]) -> None:
        if not segments:
            raise ParameterError('a hand path needs at least one segment')
        for a, b in zip(segments, segments[1:]):
            if b.t0 < a.t1:
                raise ParameterError(f'hand path segments overlap at t = {b.t0!r} s')
        for s in segments:
            if not s.t1 > s.t0:
                raise ParameterError(f'hand path segment must end after it starts: {s!r}')
            if s.kind not in ('line', 'arc'):
                raise ParameterError(f'unknown hand path segment kind {s.kind!r}')
        self.segments = tuple(segments)
        self.dim = len(segments[0].start)
        self._ends = [self._at(s, 1.0)[0] for s in self.segments]

    def _at(self, s: Segment, tau: float) -> tuple[list[float], list[float]]:
        """Position and velocity at the fraction ``tau`` of segment ``s``."""
        duration = s.t1 - s.t0
        u = 0.5 * (1.0 - math.cos(math.pi * tau))
        du = 0.5 * math.pi * math.sin(math.pi * tau) / duration
        if s.kind == 'line':
            r = [a + u * (b - a) for a, b in zip(s.start, s.end)]
            rd = [du * (b - a) for a, b in zip(s.start, s.end)]
            return r, rd
        rel = [a - c for a, c in zip(s.start, s.center)]
        theta = u * s.angle
        r_rel = _rotate(rel, s.axis, theta)
        r = [c + v for c, v in zip(s.center, r_rel)]
        # d/dt of R(theta) rel = omega x (R rel), omega = axis dtheta/dt.
        w = du * s.angle
        if self.dim == 2:
            rd = [-w * r_rel[1], w * r_rel[0]]
        else:
            k = s.axis
            rd = [w * (k[1] * r_rel[2] - k[2] * r_rel[1]),
                  w * (k[2] * r_rel[0] - k[0] * r_rel[2]),
                  w * (k[0] * r_rel[1] - k[1] * r_rel[0])]
        return r, rd

    def __call__(self, t: float) -> tuple[list[float], list[float]]:
        still = [0.0] * self.dim
        if t <= self.segments[0].t0:
            return list(self.segments[0].start), still
        for i, s in enumerate(self.segments):
            if t < s.t1:
                if t < s.t0:
                    return list(self._ends[i - 1]), still
                return self._at(s, (t - s.t0) / (s.t1 - s.t0))
        return list(self._ends[-1]), still


@dataclass(frozen=True)
class NdScenario:
    """An N-DOF experiment: device, environment, hand path, and the sliding window.

    ``device`` is ``cartesian`` or ``planar_arm`` with ``device_params`` (keyword arguments of
    :func:`cartesian_device` / :func:`planar_arm_device`, without dt, hand and position);
    ``start`` is the tool's start point in task space [m] (the arm starts there at rest, elbow
    ``elbow``). ``slide`` is the window [s] over which the hand slides along the surface.
    ``hand_force`` is a constant push added to the hand's spring and damper [N] (the paper's
    Section III human is 1 N and no spring). ``guards`` are in task space (``edcc_normal``
    damps along task-space normals); ``joint_guards`` in joint space (``tdpa`` and
    ``edcc_axis`` damp joint velocities), the same as ``guards`` if None (a Cartesian device,
    whose joints are its task axes).
    """

    name: str
    description: str
    device: str
    device_params: Mapping[str, object]
    environment: str
    environment_params: Mapping[str, float]
    start: Vector
    path: tuple[Segment, ...]
    slide: tuple[float, float]
    duration: float
    dt: float = 1e-3
    hand_stiffness: float = 500.0
    hand_damping: float = 2.0
    hand_force: Vector = ()
    guards: NdGuards = field(default_factory=NdGuards)
    joint_guards: NdGuards | None = None
    elbow: float = 1.0
    divergence_limit: float = 0.5
    prediction: str = 'velocity'

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def task_dim(self) -> int:
        return len(self.start)

    def make_environment(self) -> CartesianEnvironment:
        return make_cartesian_environment(self.environment, self.task_dim,
                                          **self.environment_params)

    def make_hand(self) -> Hand:
        return Hand(self.hand_stiffness, self.hand_damping, HandPath(self.path), self.hand_force)

    def start_joints(self) -> list[float]:
        if self.device == 'planar_arm':
            return self._arm().inverse(self.start, self.elbow)
        return list(self.start)

    def _arm(self) -> PlanarArm2:
        p = self.device_params
        return PlanarArm2(float(p.get('l1', 0.2)), float(p.get('l2', 0.2)))  # type: ignore

    def make_device(self) -> MultiDofDevice:
        kw = dict(self.device_params)
        if self.device == 'cartesian':
            return cartesian_device(self.dt, hand=self.make_hand(), position=self.start,
                                    axes=self.task_dim, **kw)  # type: ignore[arg-type]
        if self.device == 'planar_arm':
            return planar_arm_device(self.dt, hand=self.make_hand(),
                                     position=self.start_joints(), **kw)  # type: ignore
        raise ParameterError(f'unknown N-DOF device {self.device!r}; expected cartesian or '
                             'planar_arm')

    def inertia(self) -> list[float]:
        """The device's joint-space inertia per joint [kg or kg·m^2] (the passivation's
        ``model`` prediction): each axis's mass, or the arm's joint inertias."""
        p = self.device_params
        if self.device == 'planar_arm':
            value = p.get('inertia', (0.008, 0.004))
            joints = 2
        else:
            value = p.get('mass', 0.2)
            joints = self.task_dim
        if isinstance(value, (int, float)):
            return [float(value)] * joints
        return [float(v) for v in value]  # type: ignore[attr-defined]

    def reference_joints(self, env: CartesianEnvironment) -> list[float]:
        """q* of ``edcc_axis``: the joints at the surface point nearest to the start."""
        anchor = env.anchor(self.start)
        if self.device == 'planar_arm':
            return self._arm().inverse(anchor, self.elbow)
        return anchor


def _unit(v: Sequence[float]) -> Vector:
    n = math.sqrt(sum(c * c for c in v))
    return tuple(c / n for c in v)


def _along(p: Sequence[float], d: Sequence[float], s: float) -> Vector:
    return tuple(a + s * b for a, b in zip(p, d))


def _press_slide(start: Vector, surface: Vector, normal: Vector, tangent: Vector,
                 depth: float, length: float, t: Sequence[float]) -> tuple[Segment, ...]:
    """Approach and press to ``depth`` behind ``surface`` along ``normal``, slide ``length``
    along ``tangent``, release to 0.05 m outside. ``t``: the six segment boundaries [s]."""
    press = _along(surface, normal, depth)
    slid = _along(press, tangent, length)
    out = _along(_along(surface, tangent, length), normal, -0.05)
    return (Segment(t[0], t[1], 'line', start, press),
            Segment(t[2], t[3], 'line', press, slid),
            Segment(t[4], t[5], 'line', slid, out))


_TIMES = (0.0, 0.4, 0.8, 1.8, 2.0, 2.4)
_CART = {'mass': 0.2, 'damping': 0.0, 'max_effort': 100.0}
#: Task-space guards: the 1-DOF default threshold (0.1 mm/s), and a force cap at what the
#: actuators can apply (the device's 100 N). No damping cap: the ``model`` prediction sizes
#: f_d with the quadratic a held force obeys, whose maximiser caps it where it should be
#: (docs/multidof.md, "Why the constant-velocity prediction loses energy").
_GUARDS = NdGuards(velocity_threshold=1e-4, max_force=100.0)
#: The arm's joint-space guards (TDPA and per-joint EDCC damp joint velocities): the task
#: threshold over the 0.2 m links, and the joints' 20 N·m.
_ARM_JOINT_GUARDS = NdGuards(velocity_threshold=5e-4, max_force=20.0)
_WALL = {'stiffness': 18000.0, 'damping': 0.0}

_N_WALL = _unit((2.0, 1.0, 2.0))
_T_WALL = _unit((1.0, 0.0, -1.0))
_N_C1, _N_C2 = _unit((1.0, 1.0, 0.0)), (0.0, 0.0, 1.0)
_T_CORNER = _unit((1.0, -1.0, 0.0))
_CORNER_POINT = (0.1 * _N_C1[0], 0.1 * _N_C1[1], 0.1)


def _sphere_path() -> tuple[Segment, ...]:
    r_press = 0.05 - 0.02
    return (Segment(0.0, 0.4, 'line', (0.15, 0.0, 0.0), (r_press, 0.0, 0.0)),
            Segment(0.8, 2.3, 'arc', (r_press, 0.0, 0.0), center=(0.0, 0.0, 0.0),
                    axis=_unit((0.0, 1.0, 1.0)), angle=math.pi),
            Segment(2.5, 2.9, 'line', (-r_press, 0.0, 0.0), (-0.1, 0.0, 0.0)))


def _corner_path() -> tuple[Segment, ...]:
    d = 0.02
    press = tuple(c + d * (a + b) for c, a, b in zip(_CORNER_POINT, _N_C1, _N_C2))
    slid = _along(press, _T_CORNER, 0.1)
    out = tuple(c - 0.05 * (a + b) for c, a, b in zip(slid, _N_C1, _N_C2))
    return (Segment(0.0, 0.4, 'line', (0.0, 0.0, 0.0), press),
            Segment(0.8, 1.8, 'line', press, slid),
            Segment(2.0, 2.4, 'line', slid, out))


def _arm_path() -> tuple[Segment, ...]:
    return _press_slide((0.1, 0.15), (0.1, 0.25), (0.0, 1.0), (1.0, 0.0), 0.02, 0.12,
                        _TIMES)


NDOF_SCENARIOS: Registry[str, NdScenario] = Registry('N-DOF scenario', items=(
    (s.name, s) for s in (
        NdScenario(
            'wall_3d_slide', 'press into an oblique 18 kN/m plane (normal (2,1,2)/3) with a '
            'hand (500 N/m, 2 N·s/m) and slide 0.1 m along it',
            'cartesian', _CART, 'plane',
            {**_WALL, 'normal_x': _N_WALL[0], 'normal_y': _N_WALL[1], 'normal_z': _N_WALL[2],
             'offset': 0.1},
            (0.0, 0.0, 0.0),
            _press_slide((0.0, 0.0, 0.0), _along((0.0, 0.0, 0.0), _N_WALL, 0.1), _N_WALL,
                         _T_WALL, 0.02, 0.1, _TIMES),
            (0.8, 1.8), 2.6, guards=_GUARDS, prediction='model'),
        NdScenario(
            'sphere_3d', 'press 20 mm into an 18 kN/m sphere (R = 50 mm) from outside and '
            'circle half way around it',
            'cartesian', _CART, 'sphere', {**_WALL, 'radius': 0.05},
            (0.15, 0.0, 0.0), _sphere_path(), (0.8, 2.3), 3.1, guards=_GUARDS,
            prediction='model'),
        NdScenario(
            'corner_3d', 'press into the inside corner of two 18 kN/m walls (normals '
            '(1,1,0)/sqrt2 and (0,0,1)) and slide 0.1 m along their edge',
            'cartesian', _CART, 'corner',
            {**_WALL, 'normal1_x': _N_C1[0], 'normal1_y': _N_C1[1], 'normal1_z': 0.0,
             'offset1': 0.1, 'normal2_x': 0.0, 'normal2_y': 0.0, 'normal2_z': 1.0,
             'offset2': 0.1},
            (0.0, 0.0, 0.0), _corner_path(), (0.8, 1.8), 2.6, guards=_GUARDS,
            prediction='model'),
        NdScenario(
            'planar_arm_wall', '2-link planar arm (0.2 m + 0.2 m) pressing into an 18 kN/m '
            'wall at y = 0.25 m and sliding 0.12 m along it',
            'planar_arm', {'l1': 0.2, 'l2': 0.2, 'inertia': (0.008, 0.004), 'damping': 0.0,
                           'max_effort': 20.0},
            'plane', {**_WALL, 'normal_x': 0.0, 'normal_y': 1.0, 'normal_z': 0.0,
                      'offset': 0.25},
            (0.1, 0.15), _arm_path(), (0.8, 1.8), 2.6, guards=_GUARDS,
            joint_guards=_ARM_JOINT_GUARDS, prediction='model'),
    )))


#: The held-out settings (:func:`held_out_scenarios`): wall stiffnesses [N/m] and slide
#: durations [s] around the registered scenarios' 18 kN/m and 1 s.
HELD_OUT_STIFFNESS = (9000.0, 18000.0, 36000.0)
HELD_OUT_SLIDE = (0.5, 1.0, 2.0)


def _random_unit(rng: random.Random) -> Vector:
    while True:
        v = tuple(rng.gauss(0.0, 1.0) for _ in range(3))
        if math.sqrt(sum(c * c for c in v)) > 1e-3:
            return _unit(v)


def _cross(a: Sequence[float], b: Sequence[float]) -> Vector:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def held_out_scenarios(count: int, seed: int = 0) -> list[NdScenario]:
    """``count`` Cartesian scenarios that no guard or constant was chosen on: planes and
    corners (alternately) with seeded random inward normals, a stiffness from
    :data:`HELD_OUT_STIFFNESS` and a slide duration from :data:`HELD_OUT_SLIDE`, otherwise as
    ``wall_3d_slide`` / ``corner_3d`` (start at the origin, surfaces 0.1 m away, a 20 mm
    press, a 0.1 m slide). The corners' walls meet at 60 to 120 degrees."""
    if not 1 <= count <= 10_000:
        raise ParameterError(f'held-out count must be 1..10000, got {count!r}')
    rng = random.Random(seed)
    out = []
    for i in range(count):
        stiffness = rng.choice(HELD_OUT_STIFFNESS)
        t_slide = rng.choice(HELD_OUT_SLIDE)
        n1 = _random_unit(rng)
        times = (0.0, 0.4, 0.8, 0.8 + t_slide, 1.0 + t_slide, 1.4 + t_slide)
        law = {'stiffness': stiffness, 'damping': 0.0}
        if i % 2 == 0:
            tangent = _unit(_cross(n1, _random_unit(rng)))
            path = _press_slide((0.0, 0.0, 0.0), _along((0.0, 0.0, 0.0), n1, 0.1), n1,
                                tangent, 0.02, 0.1, times)
            kind, env = 'plane', {**law, 'normal_x': n1[0], 'normal_y': n1[1],
                                  'normal_z': n1[2], 'offset': 0.1}
        else:
            while True:
                n2 = _random_unit(rng)
                if abs(sum(a * b for a, b in zip(n1, n2))) <= 0.5:
                    break
            c = sum(a * b for a, b in zip(n1, n2))
            # The edge point in span(n1, n2) with n1 . x = n2 . x = 0.1.
            point = tuple(0.1 / (1.0 + c) * (a + b) for a, b in zip(n1, n2))
            press = tuple(p + 0.02 * (a + b) for p, a, b in zip(point, n1, n2))
            slid = _along(press, _unit(_cross(n1, n2)), 0.1)
            out_point = tuple(p - 0.05 * (a + b) for p, a, b in zip(slid, n1, n2))
            path = (Segment(times[0], times[1], 'line', (0.0, 0.0, 0.0), press),
                    Segment(times[2], times[3], 'line', press, slid),
                    Segment(times[4], times[5], 'line', slid, out_point))
            kind, env = 'corner', {**law, 'normal1_x': n1[0], 'normal1_y': n1[1],
                                   'normal1_z': n1[2], 'offset1': 0.1, 'normal2_x': n2[0],
                                   'normal2_y': n2[1], 'normal2_z': n2[2], 'offset2': 0.1}
        out.append(NdScenario(
            f'held_out_{i}_{kind}', f'held-out {kind}, {stiffness:g} N/m, {t_slide:g} s slide',
            'cartesian', _CART, kind, env, (0.0, 0.0, 0.0), path, (times[2], times[3]),
            times[5] + 0.2, guards=_GUARDS, prediction='model'))
    return out


def least_passive_hand_damping(scenario: NdScenario) -> float:
    """The least hand damping [N·s/m] with which ``scenario``'s hand model feeds no energy
    in by itself: 0 on the Cartesian device, whose hand is part of each axis's exactly
    integrated linear plant; on the planar arm, whose hand force is sampled at the start of
    each sample and held over it through ``J(q)^T``, ``K_h dt / 2``, the negative damping of
    the hold's half-sample lag (the term of Colgate's bound). Below it the arm's hand alone
    pumps the joints up, with no wall at all (docs/multidof.md)."""
    if scenario.device == 'planar_arm':
        return scenario.hand_stiffness * scenario.dt / 2.0
    return 0.0


def stiff_settings(scenario: NdScenario) -> NdScenario:
    """``scenario`` at the stiff settings (docs/multidof.md, "The stiff settings"): the same
    wall, path and guards, but actuators without a limit (as the paper's Section III
    simulation, and the 1-DOF ``wall_18k``) and the hand's damper down to
    :func:`least_passive_hand_damping`. The passivation's force caps, which stand for the
    actuators' limit, go with it. Nothing then bounds the sampled wall's instability: without
    passivation the tool leaves ``divergence_limit``."""
    def uncapped(g: NdGuards) -> NdGuards:
        return replace(g, max_force=math.inf)
    return replace(scenario, hand_damping=least_passive_hand_damping(scenario),
                   device_params={**scenario.device_params, 'max_effort': math.inf},
                   guards=uncapped(scenario.guards),
                   joint_guards=(None if scenario.joint_guards is None
                                 else uncapped(scenario.joint_guards)))


def get_nd_scenario(name: str) -> NdScenario:
    """Look an N-DOF scenario up by name, with a clear error if unknown."""
    return NDOF_SCENARIOS.lookup(name)


#: N-DOF scenarios with a Cartesian device: one plant per axis, which the device emulator runs
#: (the planar arm's hand acts through the whole arm's Jacobian, which per-axis loops lack).
EMULATED_ND_SCENARIOS = tuple(name for name, s in NDOF_SCENARIOS.items()
                              if s.device == 'cartesian')


#: The encoder resolution an emulated axis gets when the scenario's device has exact
#: positions [m]. Quantization alone moves the measured energy by up to about |f| q per
#: sample, 6e-5 J at 1 um under a 60 N impact, which is more than the 1e-4 J the N-DOF
#: passivation is asked to hold (docs/multidof-graph.md, "On the emulator").
EMULATED_RESOLUTION = 1e-7


def device_conversions(scenario: NdScenario) -> list[JointConversion]:
    """The encoder and amplifier of each axis of ``scenario``'s device, as the emulator
    builds them and the driver must convert with: the axis's encoder resolution
    (:data:`EMULATED_RESOLUTION` if it has none) and effort limit (10 N if none), by
    :func:`~edcc_ros.core.device.conversion.conversion_for`."""
    out = []
    for loop in scenario.make_device().loops:
        resolution = loop.resolution if loop.resolution > 0 else EMULATED_RESOLUTION
        max_effort = loop.max_effort if math.isfinite(loop.max_effort) else 10.0
        out.append(conversion_for(resolution, max_effort))
    return out


@dataclass
class NdTrajectory:
    """Per-sample records of one N-DOF run, SI units; arrays have ``steps`` rows.

    Joint space (n columns): ``q``, ``qd``, ``fc_joint``, ``force`` (commanded f),
    ``applied`` (applied f, resisting sign), ``passivation_joint`` (f_d).
    Task space (m columns): ``x`` (fk of the sampled q), ``true_x``, ``fc`` (environment
    force), ``applied_task`` and ``passivation`` (the task-space forces F with J^T F equal
    to the joint forces). Faces (K columns): ``depth``, ``face_energy``; ``normal`` is
    (steps, K, m).
    """

    scenario: str
    method: str
    variant: str
    dt: float
    slide: tuple[float, float]
    time: Array
    q: Array
    qd: Array
    x: Array
    true_x: Array
    fc: Array
    fc_joint: Array
    force: Array
    applied: Array
    applied_task: Array
    passivation_joint: Array
    passivation: Array
    energy: Array
    face_energy: Array
    depth: Array
    normal: Array
    diverged: bool = False
    counters: dict[str, int] = field(default_factory=dict)

    @property
    def steps(self) -> int:
        return len(self.time)


def simulate_nd(scenario: NdScenario, method: str, variant: str = 'dissipative',
                guards: NdGuards | None = None,
                prediction: str | None = None, command_delay: int = 0) -> NdTrajectory:
    """Run ``scenario`` with a registered N-DOF ``method`` (:func:`nd_method_names`).

    The run stops early, flagged ``diverged``, if the tool leaves ``divergence_limit`` [m]
    around its start or the state stops being finite.

    :param guards: instead of the scenario's (``guards`` or ``joint_guards`` by method).
    :param prediction: instead of the scenario's (:data:`edcc_ros.core.multidof.PREDICTIONS`).
    :param command_delay: D [samples]: f[k] acts over [k+D, k+D+1], as timed commands that
        all arrive in time (zero before the first); the controller predicts across D.
    """
    rule = NDOF_REGISTRY.lookup(method)
    env = scenario.make_environment()
    device = scenario.make_device()
    kin = device.kinematics
    nj, m, faces = device.joints, kin.task_dim, env.faces
    if guards is None:
        guards = (scenario.guards if rule.task_space_guards or scenario.joint_guards is None
                  else scenario.joint_guards)
    pas = MultiDofPassivator(scenario.dt, nj, method, variant, guards, faces,
                             inertia=scenario.inertia(),
                             prediction=prediction or scenario.prediction,
                             command_delay=command_delay,
                             unanswered='zero' if command_delay else 'hold')
    # The efforts sent and not yet acting: slot k % D acts over [k, k+1].
    in_flight = [[0.0] * nj for _ in range(command_delay)]
    reference = scenario.reference_joints(env)
    steps = scenario.steps
    cols = {name: np.zeros((steps, width)) for name, width in (
        ('q', nj), ('qd', nj), ('x', m), ('true_x', m), ('fc', m), ('fc_joint', nj),
        ('force', nj), ('applied', nj), ('applied_task', m), ('passivation_joint', nj),
        ('passivation', m), ('face_energy', faces), ('depth', faces))}
    energy = np.zeros(steps)
    normal = np.zeros((steps, faces, m))
    contact = env.new_contact()
    jac = kin.new_jacobian()
    x, xd, true_x = [0.0] * m, [0.0] * m, [0.0] * m
    fc_joint = [0.0] * nj
    grads = [[0.0] * nj for _ in range(faces)]
    shares = [[0.0] * nj for _ in range(faces)]
    effort = [0.0] * nj
    applied_prev = [0.0] * nj
    start = list(scenario.start)
    limit = scenario.divergence_limit
    diverged, done = False, steps
    for k in range(steps):
        kin.fk_into(device.true_position, true_x)
        dist = math.sqrt(sum((a - b) ** 2 for a, b in zip(true_x, start)))
        if not (math.isfinite(dist) and dist <= limit):
            diverged, done = True, k
            break
        device.read()
        y, v = device.position, device.velocity
        kin.fk_into(y, x)
        kin.jacobian_into(y, jac)
        times(jac, v, xd)
        env.evaluate(x, xd, contact)
        transpose_times(jac, contact.force, fc_joint)
        for i in range(faces):
            transpose_times(jac, contact.normal[i], grads[i])
            fn = contact.normal_force[i]
            for j in range(nj):
                shares[i][j] = fn * grads[i][j]
        f = pas.step(y, v, fc_joint, applied_prev, reference, contact.depth, grads, shares)
        if command_delay:
            sent = in_flight[k % command_delay]
            for j in range(nj):
                effort[j] = -sent[j]
                sent[j] = f[j]
        else:
            for j in range(nj):
                effort[j] = -f[j]
        applied = device.write(effort)
        for j in range(nj):
            applied_prev[j] = -applied[j]
        cols['q'][k] = y
        cols['qd'][k] = v
        cols['x'][k] = x
        cols['true_x'][k] = true_x
        cols['fc'][k] = contact.force
        cols['fc_joint'][k] = fc_joint
        cols['force'][k] = f
        cols['applied'][k] = applied_prev
        cols['passivation_joint'][k] = pas.passivation_force
        cols['face_energy'][k] = (pas.face_energy if method == 'edcc_normal'
                                  else [math.nan] * faces)
        cols['depth'][k] = contact.depth
        normal[k] = contact.normal
        energy[k] = pas.energy
        if not isinstance(kin, CartesianKinematics):
            cols['applied_task'][k] = solve_transpose(jac, applied_prev)
            cols['passivation'][k] = solve_transpose(jac, pas.passivation_force)
        else:
            cols['applied_task'][k] = applied_prev
            cols['passivation'][k] = pas.passivation_force
    trimmed = {name: col[:done] for name, col in cols.items()}
    return NdTrajectory(
        scenario=scenario.name, method=method, variant=variant, dt=scenario.dt,
        slide=scenario.slide, time=np.arange(done, dtype=np.float64) * scenario.dt,
        energy=energy[:done],
        normal=normal[:done], diverged=diverged,
        counters={'velocity_guard': pas.velocity_guard_count,
                  'force_guard': pas.force_guard_count,
                  'damping_guard': pas.damping_guard_count,
                  'passivation': pas.passivation_count,
                  'saturation': device.saturation_count},
        **trimmed)
