"""Kinematics of N-DOF haptic devices: forward kinematics, Jacobian, and ``tau = J^T F``.

A device has ``n`` joints with coordinates ``q`` (the encoders' coordinates, SI units, m or
rad) and a tool point ``x`` in an ``m``-dimensional task space (m). The virtual environments
(:mod:`edcc_ros.core.cartesian`) live in task space; the energy observer and the actuators live
in joint space. The Jacobian ``J(q) = dx/dq`` (m x n) connects them:

* velocities: ``dx/dt = J(q) dq/dt``;
* efforts: a task-space force ``F`` is applied through the joint efforts ``tau = J(q)^T F``,
  which does the same power, ``tau . dq/dt = F . dx/dt`` (the principle of virtual work).

The sign convention of the package carries over unchanged (docs/conventions.md): a force ``f``
*resisting* the device in task space maps to the resisting joint force ``J^T f`` and the
actuators apply ``-J^T f``.

The methods write into caller-owned lists so that a per-sample loop allocates nothing; they
also return that list for convenience. Plain Python floats are used because n, m <= 3: a
3-vector dot product in Python is several times faster than the same ``numpy`` call (numpy's
per-call overhead is about a microsecond; see docs/multidof.md, "Hot path").
"""

from __future__ import annotations

from abc import ABC, abstractmethod
import math
from typing import Sequence

from edcc_ros.core.validation import ParameterError, positive


class Kinematics(ABC):
    """The geometry of a device: ``x = fk(q)`` and ``J(q)``."""

    #: number of joints n
    joints: int
    #: task-space dimension m
    task_dim: int

    @abstractmethod
    def fk_into(self, q: Sequence[float], out: list[float]) -> list[float]:
        """Write the tool position x(q) [m] into ``out`` (length m) and return it."""

    @abstractmethod
    def jacobian_into(self, q: Sequence[float], out: list[list[float]]) -> list[list[float]]:
        """Write J(q) (m rows of n) into ``out`` and return it [m/m or m/rad]."""

    def fk(self, q: Sequence[float]) -> list[float]:
        """x(q) [m] in a new list (for setup and analysis; the loop uses :meth:`fk_into`)."""
        return self.fk_into(q, [0.0] * self.task_dim)

    def jacobian(self, q: Sequence[float]) -> list[list[float]]:
        """J(q) in a new m x n list of lists."""
        return self.jacobian_into(q, [[0.0] * self.joints for _ in range(self.task_dim)])

    def new_jacobian(self) -> list[list[float]]:
        """A zeroed m x n buffer for :meth:`jacobian_into`."""
        return [[0.0] * self.joints for _ in range(self.task_dim)]

    def check(self, q: Sequence[float]) -> None:
        """Raise a one-line ParameterError if ``q`` has the wrong length or is not finite."""
        if len(q) != self.joints:
            raise ParameterError(f'{type(self).__name__} has {self.joints} joints, '
                                 f'got {len(q)} coordinates')
        for i, v in enumerate(q):
            if not math.isfinite(v):
                raise ParameterError(f'joint {i} coordinate must be finite, got {v!r}')


def transpose_times(jac: Sequence[Sequence[float]], force: Sequence[float],
                    out: list[float]) -> list[float]:
    """``out = J^T F``: the joint efforts that apply the task-space force ``F`` [N or N·m]."""
    n = len(out)
    for j in range(n):
        out[j] = 0.0
    for i, row in enumerate(jac):
        fi = force[i]
        for j in range(n):
            out[j] += row[j] * fi
    return out


def times(jac: Sequence[Sequence[float]], qdot: Sequence[float], out: list[float]) -> list[float]:
    """``out = J qdot``: the task-space velocity [m/s]."""
    for i, row in enumerate(jac):
        s = 0.0
        for j, v in enumerate(qdot):
            s += row[j] * v
        out[i] = s
    return out


class CartesianKinematics(Kinematics):
    """A Cartesian (gantry) device: ``n`` decoupled linear axes, ``x = q``, ``J = I``."""

    def __init__(self, axes: int = 3) -> None:
        if not 1 <= axes <= 6:
            raise ParameterError(f'a Cartesian device has 1..6 axes, got {axes!r}')
        self.joints = self.task_dim = int(axes)

    def fk_into(self, q: Sequence[float], out: list[float]) -> list[float]:
        for i in range(self.joints):
            out[i] = q[i]
        return out

    def jacobian_into(self, q: Sequence[float], out: list[list[float]]) -> list[list[float]]:
        n = self.joints
        for i in range(n):
            row = out[i]
            for j in range(n):
                row[j] = 1.0 if i == j else 0.0
        return out


class PlanarArm2(Kinematics):
    """A 2-link planar arm with revolute joints at the base and the elbow.

    ``q = (q1, q2)`` [rad]: q1 from the task x axis to link 1, q2 from link 1 to link 2.
    ``x = (l1 c1 + l2 c12, l1 s1 + l2 s12)`` [m], with ``c12 = cos(q1 + q2)``. J is singular
    where ``sin(q2) = 0`` (arm stretched or folded): there a task force along link 2 maps to
    no joint effort, and the device cannot render it.

    :param l1: length of link 1 [m].
    :param l2: length of link 2 [m].
    """

    joints = 2
    task_dim = 2

    def __init__(self, l1: float = 0.2, l2: float = 0.2) -> None:
        self.l1 = positive('planar arm l1', l1)
        self.l2 = positive('planar arm l2', l2)

    def fk_into(self, q: Sequence[float], out: list[float]) -> list[float]:
        a, b = q[0], q[0] + q[1]
        out[0] = self.l1 * math.cos(a) + self.l2 * math.cos(b)
        out[1] = self.l1 * math.sin(a) + self.l2 * math.sin(b)
        return out

    def jacobian_into(self, q: Sequence[float], out: list[list[float]]) -> list[list[float]]:
        a, b = q[0], q[0] + q[1]
        s1, c1 = self.l1 * math.sin(a), self.l1 * math.cos(a)
        s12, c12 = self.l2 * math.sin(b), self.l2 * math.cos(b)
        out[0][0] = -s1 - s12
        out[0][1] = -s12
        out[1][0] = c1 + c12
        out[1][1] = c12
        return out

    def inverse(self, x: Sequence[float], elbow: float = 1.0) -> list[float]:
        """Joint angles that put the tool at ``x`` (``elbow`` +1 or -1 picks the branch).

        Raises ParameterError outside the workspace ``|l1 - l2| <= |x| <= l1 + l2``.
        """
        r2 = x[0] * x[0] + x[1] * x[1]
        c2 = (r2 - self.l1 ** 2 - self.l2 ** 2) / (2.0 * self.l1 * self.l2)
        if not -1.0 <= c2 <= 1.0:
            raise ParameterError(f'point {tuple(x)!r} is outside the planar arm workspace')
        q2 = math.copysign(math.acos(c2), elbow)
        q1 = math.atan2(x[1], x[0]) - math.atan2(self.l2 * math.sin(q2),
                                                 self.l1 + self.l2 * math.cos(q2))
        return [q1, q2]


def solve_transpose(jac: Sequence[Sequence[float]], effort: Sequence[float]) -> list[float]:
    """The task-space force F with ``J^T F = effort`` for a square, regular J (n = m <= 3).

    Used to express a joint-space passivation force in task space for analysis (Gaussian
    elimination with partial pivoting). Raises ParameterError at a singularity.
    """
    n = len(effort)
    a = [[float(jac[i][j]) for i in range(n)] for j in range(n)]  # J^T
    b = [float(e) for e in effort]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(a[r][c]))
        if abs(a[p][c]) < 1e-12:
            raise ParameterError('Jacobian is singular: no task force maps to this effort')
        a[c], a[p] = a[p], a[c]
        b[c], b[p] = b[p], b[c]
        for r in range(c + 1, n):
            m = a[r][c] / a[c][c]
            for k in range(c, n):
                a[r][k] -= m * a[c][k]
            b[r] -= m * b[c]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        s = b[r] - sum(a[r][k] * x[k] for k in range(r + 1, n))
        x[r] = s / a[r][r]
    return x
