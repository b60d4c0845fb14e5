"""Passivation in N DOF: the joint-space energy observer, TDPA and two EDCC candidates.

Notation as the paper (Section II) and :mod:`edcc_ros.core.passivation`, in joint space with
``n`` joints: ``q[k]`` the sampled joint coordinates, ``qd[k]`` their velocity estimate,
``f_c[k]`` the environment's joint force (``J^T`` of its task-space force), ``f[k]`` the
output. ``f`` *resists* the device: ``f . qd`` is the power into the controller and the
actuators apply ``tau = -f`` (docs/conventions.md, unchanged in N DOF). docs/multidof.md derives
everything below.

**Observer** (eq. 1 in joint space): ``E[k] = E[k-1] + f[k-1] . (q[k] - q[k-1])`` with the
joint force actually applied over [k-1, k]. Each joint's force is held over the sample
(zero-order hold), so each term is the exact work of that joint's actuator, whatever the path
between samples and whatever the kinematics.

**Methods** (:data:`NDOF_METHODS`):

``none``         f = f_c; the observer runs.
``tdpa``         Hannaford & Ryu in N DOF, damping along the velocity vector (the form of
                 sai2-primitives' POPC): ``E_pred = E + f_c . qd dt``; if ``E_pred < 0``,
                 ``f_d = alpha qd`` with ``alpha = -E_pred / (|qd|^2 dt)``, so that the
                 predicted energy is exactly 0.
``edcc_axis``    one 1-DOF EDCC per joint (:class:`edcc_ros.core.passivation.Passivator`):
                 joint j's own energy ``E_j = sum f_j dq_j``, its memory keyed on its error
                 ``e_j = q*_j - q_j`` and its damping along that joint alone. With one joint
                 it *is* the 1-DOF controller.
``edcc_normal``  one memory per contact face keyed on that face's penetration,
                 ``e_i = -p_i`` (the 1-DOF ``e = x* - x``), fed with the energy of that face,
                 and the damping applied along the face normal only: in joint space along
                 ``g_i = dp_i/dq = J^T n_i``, ``f_d = sum_i alpha_i g_i`` with
                 ``alpha_i = -(E_pred,i - E_mem,i(e_pred,i)) / (dp_i/dt dt)`` (eq. 10 with
                 the normal rate ``dp_i/dt = g_i . qd`` for the velocity). With one face the
                 face energy is the whole observer energy E; with several (a corner) each
                 face's energy is the work of the force commanded along its normal, the rest
                 of the applied work (saturation) going to the deepest face, so that the face
                 energies always sum to E.

The EDCC variants (``dissipative``, ``strict``, ``passive``) are the 1-DOF ones (eqs. 6, 7,
13), per axis or per face. Guards as in 1 DOF: below ``velocity_threshold`` (of |qd| for
TDPA, of |qd_j| per axis, of |dp_i/dt| per face) no damping is applied, and the damping's
magnitude (|f_d| for TDPA, per axis, |alpha_i| per face: a task-space force since
``|n_i| = 1``) is capped at ``max_force``; each engagement is counted. A third guard,
:class:`NdGuards` ``max_damping``, caps the damping *coefficient* (|f_d| / speed along its
direction): beyond ``2 m / dt`` a held damping force reverses the motion within the sample
and injects the energy it was meant to absorb.

**Hot path.** :meth:`MultiDofPassivator.step` allocates nothing: inputs are read from the
caller's sequences, outputs written into preallocated lists (``force``,
``passivation_force``), and the arithmetic is on plain floats because n <= 3 (docs/multidof.md,
"Hot path", measures the choice).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

from edcc_ros.core.memory import ErrorEnergyMemory
from edcc_ros.core.passivation import Guards, Passivator, VARIANTS
from edcc_ros.core.validation import (choice, non_negative, ParameterError, positive,
                                      positive_or_inf)

NDOF_METHODS = ('none', 'tdpa', 'edcc_axis', 'edcc_normal')


@dataclass(frozen=True)
class NdGuards:
    """The 1-DOF guards plus a cap on the damping coefficient.

    :param velocity_threshold: below this speed no damping is applied [m/s or rad/s].
    :param max_force: cap on the damping force's magnitude [N or N·m]; inf for none.
    :param max_damping: cap on the damping coefficient, ``|f_d| <= max_damping |v|``
        [N·s/m or N·m·s/rad]; inf for none. A force held over one sample against a mass m
        moving at v absorbs ``f v dt - f^2 dt^2 / (2 m)``: most (m v^2 / 2) at ``f = m v /
        dt`` and *less than nothing* beyond ``2 m v / dt``, where it reverses the motion
        within the sample. ``m / dt`` (the device's mass along the damped direction over the
        sample time) is therefore the largest useful value; sai2-primitives caps its
        damping coefficient the same way.
    """

    velocity_threshold: float = 1e-4
    max_force: float = math.inf
    max_damping: float = math.inf

    def __post_init__(self) -> None:
        non_negative('velocity_threshold', self.velocity_threshold)
        positive_or_inf('max_force', self.max_force)
        positive_or_inf('max_damping', self.max_damping)

    def one_dof(self) -> Guards:
        """The 1-DOF guards the per-axis controllers run with (the damping cap is applied
        after them)."""
        return Guards(self.velocity_threshold, self.max_force)


_NONE, _TDPA, _AXIS, _NORMAL = range(4)


class MultiDofPassivator:
    """The per-sample N-DOF passivation controller (module docstring).

    Public attributes after each :meth:`step` (read them, do not write them):

    ``energy``                E[k], the joint-space observer [J]
    ``face_energy``           per face, E_i[k] (``edcc_normal``) [J]
    ``axis_energy``           per joint, E_j[k] (``edcc_axis``) [J]
    ``force``                 f[k] per joint [N or N·m] (the list :meth:`step` returns)
    ``passivation_force``     f_d[k] per joint [N or N·m]
    ``velocity_guard_count``, ``force_guard_count``, ``passivation_count``: as in 1 DOF
    ``damping_guard_count``   samples (per axis or face) where ``max_damping`` limited f_d
    """

    def __init__(self, dt: float, joints: int, method: str = 'edcc_normal',
                 variant: str = 'dissipative', guards: NdGuards | None = None, faces: int = 1,
                 memory_resolution: float = 0.0, memory_capacity: int = 1_000_000) -> None:
        self.dt = positive('time step dt', dt)
        if not 1 <= joints <= 16:
            raise ParameterError(f'joints must be 1..16, got {joints!r}')
        if not 1 <= faces <= 8:
            raise ParameterError(f'faces must be 1..8, got {faces!r}')
        self.joints = int(joints)
        self.faces = int(faces)
        self.method = choice('N-DOF method', method, NDOF_METHODS)
        self.variant = choice('variant', variant, VARIANTS)
        self._mode = NDOF_METHODS.index(self.method)
        self.guards = guards if guards is not None else NdGuards()
        n, m = self.joints, self.faces
        self.force = [0.0] * n
        self.passivation_force = [0.0] * n
        self.axis_energy = [0.0] * n
        self.face_energy = [0.0] * m
        self.reference_energy = [math.nan] * m
        self.axes = [Passivator(dt, 'edcc', variant, self.guards.one_dof(), memory_resolution,
                                memory_capacity) for _ in range(n)]
        self.memories = [ErrorEnergyMemory(memory_resolution, memory_capacity)
                         for _ in range(m)]
        self._q_prev = [0.0] * n
        self._dq = [0.0] * n
        self._phi_prev = [[0.0] * n for _ in range(m)]
        self._deepest_prev = 0
        self.reset()

    def reset(self) -> None:
        """Forget the energies and memories, and zero every counter."""
        self.energy = 0.0
        self.steps = 0
        self.velocity_guard_count = 0
        self.force_guard_count = 0
        self.damping_guard_count = 0
        self.passivation_count = 0
        for lst in (self.force, self.passivation_force, self.axis_energy, self.face_energy):
            for i in range(len(lst)):
                lst[i] = 0.0
        for i in range(self.faces):
            self.reference_energy[i] = math.nan
            for j in range(self.joints):
                self._phi_prev[i][j] = 0.0
        for p in self.axes:
            p.reset()
        for mem in self.memories:
            mem.reset()
        self._deepest_prev = 0

    def step(self, q: Sequence[float], qd: Sequence[float], fc: Sequence[float],
             applied_prev: Sequence[float], reference: Sequence[float] = (),
             depth: Sequence[float] = (), gradient: Sequence[Sequence[float]] = (),
             face_force: Sequence[Sequence[float]] = ()) -> list[float]:
        """Observe sample k and compute its joint forces f[k] = f_c[k] + f_d[k].

        :param q: sampled joint coordinates q[k] [m or rad].
        :param qd: their velocity estimate [m/s or rad/s].
        :param fc: the environment's resisting joint force f_c[k] = J^T f [N or N·m].
        :param applied_prev: the joint force actually applied over [k-1, k] (resisting sign,
            i.e. minus the effort applied), after saturation.
        :param reference: ``edcc_axis``: the joint equilibrium q* of each axis's error.
        :param depth: ``edcc_normal``: each face's signed penetration p_i [m].
        :param gradient: ``edcc_normal``: each face's ``g_i = J^T n_i`` (n joints each).
        :param face_force: ``edcc_normal`` with several faces: each face's share of f_c in
            joint space (``f_n,i g_i``); ignored with one face (the share is f_c).
        :returns: ``force``, f[k] per joint (the actuators apply -f).
        """
        n = self.joints
        for j in range(n):
            if not (math.isfinite(q[j]) and math.isfinite(qd[j]) and math.isfinite(fc[j])
                    and math.isfinite(applied_prev[j])):
                raise ValueError(f'passivation input must be finite: joint {j}: q={q[j]!r}, '
                                 f'qd={qd[j]!r}, fc={fc[j]!r}, applied={applied_prev[j]!r}')
        first = self.steps == 0
        work = 0.0
        q_prev, dq = self._q_prev, self._dq
        if not first:
            for j in range(n):
                d = q[j] - q_prev[j]
                dq[j] = d
                work += applied_prev[j] * d
            self.energy += work
        for j in range(n):
            q_prev[j] = q[j]
        self.steps += 1
        mode = self._mode
        force, fd = self.force, self.passivation_force
        if mode == _AXIS:
            self._step_axes(q, qd, fc, applied_prev, reference)
        else:
            for j in range(n):
                fd[j] = 0.0
            if mode == _TDPA:
                self._step_tdpa(qd, fc)
            elif mode == _NORMAL:
                self._step_normal(q, qd, fc, work, first, depth, gradient, face_force)
            for j in range(n):
                force[j] = fc[j] + fd[j]
        return force

    def _step_axes(self, q: Sequence[float], qd: Sequence[float], fc: Sequence[float],
                   applied_prev: Sequence[float], reference: Sequence[float]) -> None:
        if len(reference) != self.joints:
            raise ParameterError(f'edcc_axis needs a reference for each of the {self.joints} '
                                 f'joints, got {len(reference)}')
        engaged = False
        b_max = self.guards.max_damping
        for j, p in enumerate(self.axes):
            f = p.step(q[j], qd[j], reference[j], fc[j], applied_prev[j])
            fd = p.passivation_force
            cap = b_max * abs(qd[j])
            if fd > cap or fd < -cap:
                fd = cap if fd > 0.0 else -cap
                f = fc[j] + fd
                self.damping_guard_count += 1
            self.force[j] = f
            self.passivation_force[j] = fd
            self.axis_energy[j] = p.energy
            engaged = engaged or fd != 0.0
        self.velocity_guard_count = sum(p.velocity_guard_count for p in self.axes)
        self.force_guard_count = sum(p.force_guard_count for p in self.axes)
        if engaged:
            self.passivation_count += 1

    def _step_tdpa(self, qd: Sequence[float], fc: Sequence[float]) -> None:
        dt = self.dt
        e_pred = self.energy
        speed2 = 0.0
        for j in range(self.joints):
            v = qd[j]
            e_pred += fc[j] * (v * dt)
            speed2 += v * v
        self.reference_energy[0] = 0.0
        if e_pred >= 0.0:
            return
        speed = math.sqrt(speed2)
        guards = self.guards
        if speed < guards.velocity_threshold or speed == 0.0:
            self.velocity_guard_count += 1
            return
        alpha = -e_pred / (speed2 * dt)
        if alpha > guards.max_damping:
            alpha = guards.max_damping
            self.damping_guard_count += 1
        if alpha * speed > guards.max_force:
            alpha = guards.max_force / speed
            self.force_guard_count += 1
        fd = self.passivation_force
        for j in range(self.joints):
            fd[j] = alpha * qd[j]
        self.passivation_count += 1

    def _step_normal(self, q: Sequence[float], qd: Sequence[float], fc: Sequence[float],
                     work: float, first: bool, depth: Sequence[float],
                     gradient: Sequence[Sequence[float]],
                     face_force: Sequence[Sequence[float]]) -> None:
        faces, n, dt = self.faces, self.joints, self.dt
        if len(depth) != faces or len(gradient) != faces:
            raise ParameterError(f'edcc_normal needs depth and gradient for each of its '
                                 f'{faces} faces, got {len(depth)} and {len(gradient)}')
        several = faces > 1
        if several and len(face_force) != faces:
            raise ParameterError(f'edcc_normal with {faces} faces needs the force of each')
        energies = self.face_energy
        phi_prev = self._phi_prev
        dq = self._dq
        if not first:
            if several:
                # Each face gets the work of the force commanded along it; the rest of the
                # applied work (saturation) goes to the face that was deepest, so the face
                # energies sum to E.
                rest = work
                deepest = self._deepest_prev
                for i in range(faces):
                    if i == deepest:
                        continue
                    w = 0.0
                    phi = phi_prev[i]
                    for j in range(n):
                        w += phi[j] * dq[j]
                    energies[i] += w
                    rest -= w
                energies[deepest] += rest
            else:
                energies[0] += work
        guards = self.guards
        fd = self.passivation_force
        variant = self.variant
        deepest, deepest_p = 0, -math.inf
        engaged = False
        for i in range(faces):
            p = depth[i]
            if p > deepest_p:
                deepest, deepest_p = i, p
            g = gradient[i]
            share = face_force[i] if several else fc
            energy = energies[i]
            error = -p
            memory = self.memories[i]
            memory.record(error, energy)
            pdot = 0.0
            e_pred_energy = energy
            for j in range(n):
                v = qd[j]
                pdot += g[j] * v
                e_pred_energy += share[j] * (v * dt)
            pdot_dt = pdot * dt
            e_pred = error - pdot_dt
            ref = memory.lookup(e_pred)
            if variant == 'passive':
                ref = max(ref, 0.0) if memory.last_revisit else 0.0
                violated = e_pred_energy < ref
            elif variant == 'strict':
                violated = memory.last_revisit and e_pred_energy != ref
            else:
                violated = memory.last_revisit and e_pred_energy < ref
            self.reference_energy[i] = ref
            alpha = 0.0
            if violated:
                # Sliding at constant depth has no normal rate at all: nothing to damp along.
                if pdot_dt == 0.0 or abs(pdot_dt) < guards.velocity_threshold * dt:
                    self.velocity_guard_count += 1
                else:
                    alpha = -(e_pred_energy - ref) / pdot_dt
                    cap = guards.max_damping * abs(pdot)
                    if alpha > cap or alpha < -cap:
                        alpha = cap if alpha > 0.0 else -cap
                        self.damping_guard_count += 1
                    cap = guards.max_force
                    if alpha > cap:
                        alpha = cap
                        self.force_guard_count += 1
                    elif alpha < -cap:
                        alpha = -cap
                        self.force_guard_count += 1
            if alpha != 0.0:
                engaged = True
                for j in range(n):
                    fd[j] += alpha * g[j]
            if several:
                phi = phi_prev[i]
                for j in range(n):
                    phi[j] = share[j] + alpha * g[j]
        self._deepest_prev = deepest
        if engaged:
            self.passivation_count += 1
