"""N-DOF device models: a 3-DOF Cartesian device and a 2-link planar arm, with a hand.

Every device is ``n`` joints, each behind its own encoder and actuator, and a kinematics
(:mod:`edcc_ros.core.kinematics`). Each joint runs the 1-DOF device loop of the package
(:class:`edcc_ros.core.device.loop.DeviceLoop`, lockstep): encoder quantization, actuator
saturation and the backward-difference velocity are per joint, exactly as for one joint, so a
1-joint device here *is* the 1-DOF device.

**Cartesian device** (:func:`cartesian_device`): three decoupled linear axes, each a mass with
viscous damping, held by the hand's spring and damper along that axis. Each axis is then the
linear time-invariant system of :class:`edcc_ros.core.plants.LinearPlant`, discretized exactly
(matrix exponential) under the zero-order hold: no integration error at any stiffness, the
only approximation being the hand's set-point sampled at the control rate.

**Planar arm** (:func:`planar_arm_device`): two revolute joints with a *constant diagonal
joint-space inertia* ``I_j`` and viscous joint damping ``b_j``,
``I_j q_j'' = tau_j + tau_h,j - b_j q_j'``. Why this and not full rigid-body dynamics: the
point of the arm is the nonlinear kinematics (``tau = J^T F``, a Cartesian wall that is curved
in joint space, a joint-space energy), and with constant diagonal inertia every joint is a
mass-damper integrated *exactly* under the held torque, so no integration error can be
mistaken for activity of the controller. Leaving out the Coriolis and configuration-
dependent inertia terms of a real arm changes how the arm moves, not how energy is measured:
the observer counts the work of the applied torques, whatever the plant. The hand acts at
the tool through ``tau_h = J(q)^T F_h``, with ``F_h`` computed from the true state at the
start of each sample and held over it (a sampled human, bounded: with a 500 N/m hand on a
0.2 kg tool the hand's ``omega dt`` is 0.05, and its energy error never enters the
controller's observer).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Callable, Sequence

from edcc_ros.core.device.loop import DeviceLoop
from edcc_ros.core.kinematics import (CartesianKinematics, Kinematics, PlanarArm2, times,
                                      transpose_times)
from edcc_ros.core.plants import LinearPlant
from edcc_ros.core.validation import finite, non_negative, ParameterError

#: A hand set-point in task space: time [s] -> (position [m], velocity [m/s]), each length m.
VectorSetPoint = Callable[[float], tuple[Sequence[float], Sequence[float]]]


@dataclass(frozen=True)
class Hand:
    """The user's hand: a spring and damper to a moving set-point, plus a constant push.

    ``F_h = K_h (r(t) - x) + B_h (r'(t) - x') + F_0`` [N], in task space.

    :param stiffness: K_h [N/m].
    :param damping: B_h [N·s/m].
    :param setpoint: r(t), r'(t); None for a hand that only pushes with ``force``.
    :param force: F_0 [N], one value per task axis (empty for none).
    """

    stiffness: float = 0.0
    damping: float = 0.0
    setpoint: VectorSetPoint | None = None
    force: Sequence[float] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        non_negative('hand stiffness', self.stiffness)
        non_negative('hand damping', self.damping)
        for i, f in enumerate(self.force):
            finite(f'hand force[{i}]', f)
        if (self.stiffness or self.damping) and self.setpoint is None:
            raise ParameterError('a hand with stiffness or damping needs a setpoint')


def _per_axis(name: str, value: float | Sequence[float], n: int) -> list[float]:
    if isinstance(value, (int, float)):
        return [float(value)] * n
    values = [float(v) for v in value]
    if len(values) != n:
        raise ParameterError(f'{name} needs 1 or {n} values, got {len(values)}')
    return values


class _SharedSetPoint:
    """Evaluates a vector set-point once per time and hands out its axes (no re-evaluation
    per axis)."""

    def __init__(self, setpoint: VectorSetPoint) -> None:
        self.setpoint = setpoint
        self._t = math.nan
        self._r: Sequence[float] = ()
        self._rd: Sequence[float] = ()

    def axis(self, i: int) -> Callable[[float], tuple[float, float]]:
        def sp(t: float) -> tuple[float, float]:
            if t != self._t:
                self._r, self._rd = self.setpoint(t)
                self._t = t
            return float(self._r[i]), float(self._rd[i])
        return sp


class MultiDofDevice:
    """N joints, each a lockstep :class:`DeviceLoop`, with the device's kinematics.

    Per sample: :meth:`read` (encoders and velocity estimates into ``position`` and
    ``velocity``), then :meth:`write` with the joint efforts (applied to the joints, +q), which
    saturates each, integrates the plant over the sample and returns the efforts applied.
    """

    def __init__(self, kinematics: Kinematics, loops: Sequence[DeviceLoop],
                 hand: Hand | None = None, hand_through_jacobian: bool = False) -> None:
        if len(loops) != kinematics.joints:
            raise ParameterError(f'{kinematics.joints} joints need as many device loops, '
                                 f'got {len(loops)}')
        self.kinematics = kinematics
        self.loops = list(loops)
        self.joints = kinematics.joints
        self.hand = hand
        self._hand_jt = hand_through_jacobian and hand is not None
        n, m = self.joints, kinematics.task_dim
        self.position = [0.0] * n
        self.velocity = [0.0] * n
        self.applied = [0.0] * n
        self._q = [0.0] * n
        self._qd = [0.0] * n
        self._x = [0.0] * m
        self._xd = [0.0] * m
        self._fh = [0.0] * m
        self._tau_h = [0.0] * n
        self._jac = kinematics.new_jacobian()
        self.time = 0.0

    @property
    def true_position(self) -> list[float]:
        """The plant's joint coordinates (not quantized) [m or rad], a new list."""
        return [loop.plant.position for loop in self.loops]

    @property
    def true_velocity(self) -> list[float]:
        return [loop.plant.velocity for loop in self.loops]

    @property
    def saturation_count(self) -> int:
        """Joint-samples whose effort was clipped."""
        return sum(loop.saturation_count for loop in self.loops)

    def read(self) -> None:
        """Sample every encoder into ``position`` and its velocity estimate into ``velocity``."""
        for j, loop in enumerate(self.loops):
            y, v = loop.read()
            self.position[j] = y
            self.velocity[j] = v

    def write(self, effort: Sequence[float]) -> list[float]:
        """Apply ``effort`` [N or N·m per joint] over one sample; returns the applied efforts
        (saturated) in ``applied``."""
        if self._hand_jt:
            self._hold_hand_torque()
        for j, loop in enumerate(self.loops):
            self.applied[j] = loop.write(effort[j])
        self.time += self.loops[0].dt
        return self.applied

    def _hold_hand_torque(self) -> None:
        """The hand's tool force at the start of the sample, as joint torques held over it."""
        hand = self.hand
        assert hand is not None
        kin = self.kinematics
        for j, loop in enumerate(self.loops):
            self._q[j] = loop.plant.position
            self._qd[j] = loop.plant.velocity
        kin.fk_into(self._q, self._x)
        kin.jacobian_into(self._q, self._jac)
        times(self._jac, self._qd, self._xd)
        fh = self._fh
        if hand.setpoint is not None:
            r, rd = hand.setpoint(self.time)
            for i in range(kin.task_dim):
                fh[i] = hand.stiffness * (r[i] - self._x[i]) + hand.damping * (rd[i] - self._xd[i])
        else:
            for i in range(kin.task_dim):
                fh[i] = 0.0
        for i, f0 in enumerate(hand.force):
            fh[i] += f0
        transpose_times(self._jac, fh, self._tau_h)
        for j, loop in enumerate(self.loops):
            plant = loop.plant
            assert isinstance(plant, LinearPlant)
            plant.human_force = self._tau_h[j]


def cartesian_device(dt: float, mass: float | Sequence[float] = 0.2,
                     damping: float | Sequence[float] = 0.0,
                     resolution: float | Sequence[float] = 0.0,
                     max_effort: float | Sequence[float] = math.inf,
                     hand: Hand | None = None, position: Sequence[float] = (0.0, 0.0, 0.0),
                     axes: int = 3) -> MultiDofDevice:
    """A Cartesian device of ``axes`` decoupled axes (default 3), each integrated exactly.

    :param mass: per axis (device plus hand) [kg].
    :param damping: physical viscous damping per axis [N·s/m].
    :param resolution: encoder resolution per axis [m]; 0 for exact positions.
    :param max_effort: actuator saturation per axis [N]; inf for none.
    :param hand: the user's hand, in the same (task = joint) coordinates.
    :param position: initial position [m]; the device starts at rest.
    """
    kin = CartesianKinematics(axes)
    masses = _per_axis('mass', mass, axes)
    dampings = _per_axis('damping', damping, axes)
    res = _per_axis('resolution', resolution, axes)
    limits = _per_axis('max_effort', max_effort, axes)
    start = _per_axis('position', position, axes)
    shared = (_SharedSetPoint(hand.setpoint) if hand is not None and hand.setpoint is not None
              else None)
    loops = []
    for i in range(axes):
        push = float(hand.force[i]) if hand is not None and hand.force else 0.0
        plant = LinearPlant(
            dt, masses[i], dampings[i], human_force=push,
            hand_stiffness=hand.stiffness if hand is not None else 0.0,
            hand_damping=hand.damping if hand is not None else 0.0,
            setpoint=shared.axis(i) if shared is not None else None, position=start[i])
        loops.append(DeviceLoop(plant, dt, res[i], limits[i]))
    return MultiDofDevice(kin, loops, hand)


def planar_arm_device(dt: float, l1: float = 0.2, l2: float = 0.2,
                      inertia: float | Sequence[float] = (0.008, 0.004),
                      damping: float | Sequence[float] = 0.0,
                      resolution: float | Sequence[float] = 0.0,
                      max_effort: float | Sequence[float] = math.inf,
                      hand: Hand | None = None,
                      position: Sequence[float] = (0.0, 1.5)) -> MultiDofDevice:
    """A 2-link planar arm (joint encoders, joint torques), each joint integrated exactly.

    :param l1: link lengths [m]; see :class:`edcc_ros.core.kinematics.PlanarArm2`.
    :param inertia: constant joint-space inertia per joint [kg·m^2] (module docstring).
    :param damping: viscous joint damping [N·m·s/rad].
    :param resolution: encoder resolution per joint [rad].
    :param max_effort: torque saturation per joint [N·m].
    :param hand: the hand at the tool, in task coordinates [m, N].
    :param position: initial joint angles [rad]; the arm starts at rest.
    """
    kin = PlanarArm2(l1, l2)
    inertias = _per_axis('inertia', inertia, 2)
    dampings = _per_axis('damping', damping, 2)
    res = _per_axis('resolution', resolution, 2)
    limits = _per_axis('max_effort', max_effort, 2)
    start = _per_axis('position', position, 2)
    loops = [DeviceLoop(LinearPlant(dt, inertias[j], dampings[j], position=start[j]), dt,
                        res[j], limits[j]) for j in range(2)]
    return MultiDofDevice(kin, loops, hand, hand_through_jacobian=hand is not None)
