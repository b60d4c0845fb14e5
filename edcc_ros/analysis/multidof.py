"""Figures of merit of an N-DOF run (:class:`edcc_ros.core.multidof_scenarios.NdTrajectory`).

All in SI units. ``F_d`` is the passivation force in task space (the F with ``J^T F = f_d``),
resisting sign: ``F_d . dx > 0`` is energy the passivation takes from the user.

``min_energy_j``, ``final_energy_j``   the joint-space observer's minimum and last value
``energy_below_tolerance_samples``    samples with E < -1e-4 J (the issue's tolerance)
``peak_passivation_force_n``          max |F_d|
``tangential_braking_work_j``         over the slide window: sum of ``F_d . P_t dx``, P_t the
                                      projector onto the surface's tangent space (normals of
                                      the faces in contact removed; outside contact, the
                                      nearest face's): how much the passivation brakes the
                                      user along the surface
``normal_passivation_work_j``         the same along the normals
``slide_distance_m``                  tangential distance travelled over the slide window
``max_depth_m``                       deepest penetration of any face
``normal_oscillation_m``              peak-to-peak depth of the deepest face over the slide
                                      window (a steady press is ~0; the active loop bounces)
``contact_losses``                    times the deepest face lost contact within the window
``symmetry_index``                    normal force against depth: RMS of (release force -
                                      press force at the same depth) / RMS press force, the
                                      first press against the final release (0: symmetric)
``generated_power_w``                 over the slide window: the least-squares slope of -E
                                      [W], the power the loop generates on average. A
                                      steady positive value is energy that grows without
                                      bound for as long as the contact lasts, bounded state
                                      or not (docs/multidof.md, "Does none diverge?")
``diverged``, ``steps``
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from edcc_ros.core.multidof_scenarios import NdTrajectory

#: The issue's passivity tolerance [J].
ENERGY_TOLERANCE = 1e-4


def tangent_projector(normals: np.ndarray, use: np.ndarray) -> np.ndarray:
    """``I - Q Q^T`` with Q an orthonormal basis of ``normals[use]`` (K x m)."""
    m = normals.shape[1]
    basis: list[np.ndarray] = []
    for n in normals[use]:
        v = n.astype(float).copy()
        for b in basis:
            v -= (v @ b) * b
        norm = float(np.linalg.norm(v))
        if norm > 1e-9:
            basis.append(v / norm)
    p = np.eye(m)
    for b in basis:
        p -= np.outer(b, b)
    return p


def split_work(tr: NdTrajectory, start: int, stop: int) -> tuple[float, float, float]:
    """(tangential work, normal work, tangential distance) of F_d over samples [start, stop)."""
    w_t = w_n = dist = 0.0
    stop = min(stop, tr.steps - 1)
    for k in range(start, stop):
        dx = tr.x[k + 1] - tr.x[k]
        use = tr.depth[k] > 0.0
        if not use.any():
            use = tr.depth[k] == tr.depth[k].max()
        p_t = tangent_projector(tr.normal[k], use)
        dx_t = p_t @ dx
        fd = tr.passivation[k]
        w_t += float(fd @ dx_t)
        w_n += float(fd @ (dx - dx_t))
        dist += float(np.linalg.norm(dx_t))
    return w_t, w_n, dist


def normal_symmetry(tr: NdTrajectory) -> float | None:
    """Symmetry index of the deepest face's normal force: first press against final release."""
    depth = tr.depth.max(axis=1)
    face = np.argmax(tr.depth, axis=1)
    normals = tr.normal[np.arange(tr.steps), face]
    fn = np.einsum('ij,ij->i', tr.applied_task, normals)
    inside = np.flatnonzero(depth > 0.0)
    if inside.size < 3:
        return None
    c = int(inside[0])
    out = np.flatnonzero(depth[c:] <= 0.0)
    first_end = c + int(out[0]) if out.size else tr.steps
    press = slice(c, c + int(np.argmax(depth[c:first_end])) + 1)
    last = int(inside[-1])
    before = np.flatnonzero(depth[:last] <= 0.0)
    last_start = int(before[-1]) + 1 if before.size else 0
    turn = last_start + int(np.argmax(depth[last_start:last + 1]))
    release = slice(turn, last + 1)
    pp, pf = depth[press], fn[press]
    rp, rf = depth[release], fn[release]
    if pp.size < 2 or rp.size < 2:
        return None
    order = np.argsort(pp)
    # Compare only depths the press path covered.
    keep = rp <= pp.max()
    if not keep.any():
        return None
    ref = np.interp(rp[keep], pp[order], pf[order])
    denom = math.sqrt(float(np.mean(ref * ref)))
    if denom == 0.0:
        return None
    return math.sqrt(float(np.mean((rf[keep] - ref) ** 2))) / denom


def generated_power(tr: NdTrajectory, start: int, stop: int) -> float:
    """The least-squares slope of -E over samples [start, stop) [W] (0 if fewer than 2)."""
    e = tr.energy[start:stop]
    if e.size < 2:
        return 0.0
    return -float(np.polyfit(tr.time[start:stop], e, 1)[0])


def nd_metrics(tr: NdTrajectory) -> dict[str, Any]:
    """The metrics of one run (module docstring)."""
    out: dict[str, Any] = {'steps': tr.steps, 'diverged': bool(tr.diverged)}
    if tr.steps == 0:
        return out
    start = int(round(tr.slide[0] / tr.dt))
    stop = min(int(round(tr.slide[1] / tr.dt)), tr.steps)
    w_t, w_n, dist = split_work(tr, start, stop)
    depth = tr.depth.max(axis=1)
    window = depth[start:stop]
    out.update({
        'min_energy_j': float(np.min(tr.energy)),
        'final_energy_j': float(tr.energy[-1]),
        'energy_below_tolerance_samples': int(np.count_nonzero(tr.energy < -ENERGY_TOLERANCE)),
        'peak_passivation_force_n': float(np.max(np.linalg.norm(tr.passivation, axis=1))),
        'tangential_braking_work_j': w_t,
        'normal_passivation_work_j': w_n,
        'slide_distance_m': dist,
        'max_depth_m': float(np.max(depth)),
        'normal_oscillation_m': float(np.ptp(window)) if window.size else 0.0,
        'contact_losses': int(np.count_nonzero((window[:-1] > 0.0) & (window[1:] <= 0.0))),
        'symmetry_index': normal_symmetry(tr),
        'generated_power_w': generated_power(tr, start, stop),
        'passivation_samples': int(tr.counters.get('passivation', 0)),
    })
    for key, value in tr.counters.items():
        out[f'{key}_count'] = int(value)
    return out
