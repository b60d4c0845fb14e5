"""Figures of merit of one run, from its per-sample arrays (a simulation or a bag alike).

The schema (``metrics.json``: ``{"scenarios": {SCENARIO: {METHOD: {...}}}}``) has at least
the fields below; all in SI units (m or rad, N or N·m, J).

``max_position_m``, ``final_position_m``
``min_energy_j``, ``max_energy_j``            over the whole run
``energy_at_first_exit_j``                    E at the first sample outside the wall after the
                                              first contact; null if it never leaves
``exited_after_first_contact``
``peak_passivation_force_n``                  max |f_d|
``passivation_samples``                       samples with f_d != 0
``diverged``                                  non-finite state or |position| > the limit
``steps``

and, for the paper's claims:

``first_contact_min_energy_j``                min E from first contact to first exit
``first_contact_negative_energy_samples``     samples with E < 0 over the same span
``released_to_absorbed``                      (max E - E at exit) / max E of the first contact
``first_passivation_position_m``              position where f_d first engaged inside the wall
``symmetry_index``                            RMS of (release force - press force at the same
                                              penetration) / RMS press force, first contact
``release_low_force_fraction``                fraction of the first release path where the force
                                              is below 10 % of the press force there
``late_oscillation_m``                        peak-to-peak position over the last 20 % of the run
``late_contact_fraction``                     fraction of the last 20 % spent inside the wall
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def first_contact_span(penetration: np.ndarray) -> tuple[int | None, int | None]:
    """Index of the first sample inside the wall and of the first one outside after it."""
    inside = np.flatnonzero(penetration > 0.0)
    if inside.size == 0:
        return None, None
    c = int(inside[0])
    out = np.flatnonzero(penetration[c:] <= 0.0)
    return c, (c + int(out[0]) if out.size else None)


def symmetry(penetration: np.ndarray, force: np.ndarray, start: int,
             end: int) -> tuple[float, float]:
    """(symmetry index, low-force fraction) of one contact ``[start, end)``.

    The press path runs to the deepest sample, the release path from there; the release force
    is compared with the press force interpolated at the same penetration.
    """
    p = penetration[start:end]
    f = force[start:end]
    if p.size < 3:
        return math.nan, math.nan
    turn = int(np.argmax(p))
    press_p, press_f = p[:turn + 1], f[:turn + 1]
    rel_p, rel_f = p[turn + 1:], f[turn + 1:]
    if rel_p.size == 0 or press_p.size < 2:
        return math.nan, math.nan
    order = np.argsort(press_p)
    ref = np.interp(rel_p, press_p[order], press_f[order])
    denom = math.sqrt(float(np.mean(ref * ref)))
    if denom == 0.0:
        return math.nan, math.nan
    index = math.sqrt(float(np.mean((rel_f - ref) ** 2))) / denom
    low = float(np.mean(np.abs(rel_f) < 0.1 * np.abs(ref)))
    return index, low


def _opt(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def compute_metrics(position: np.ndarray, force: np.ndarray, passivation_force: np.ndarray,
                    energy: np.ndarray, surface: float, diverged: bool) -> dict[str, Any]:
    """Metrics of one run from its per-sample arrays (see the module docstring).

    :param position: sampled position [m or rad].
    :param force: the controller force actually applied, resisting the device [N or N·m].
    :param passivation_force: f_d [N or N·m].
    :param energy: observed energy E [J].
    :param surface: the wall surface [m or rad].
    :param diverged: whether the run was stopped for divergence.
    """
    n = int(position.size)
    out: dict[str, Any] = {'steps': n, 'diverged': bool(diverged)}
    if n == 0:
        return out
    pen = position - surface
    c, ex = first_contact_span(pen)
    out['max_position_m'] = float(np.max(position))
    out['final_position_m'] = float(position[-1])
    out['min_energy_j'] = float(np.min(energy))
    out['max_energy_j'] = float(np.max(energy))
    out['energy_at_first_exit_j'] = None if ex is None else float(energy[ex])
    out['exited_after_first_contact'] = ex is not None
    out['peak_passivation_force_n'] = float(np.max(np.abs(passivation_force)))
    out['passivation_samples'] = int(np.count_nonzero(passivation_force))
    if c is not None:
        stop = ex if ex is not None else n
        span = energy[c:stop + 1] if ex is not None else energy[c:]
        out['first_contact_min_energy_j'] = float(np.min(span))
        out['first_contact_negative_energy_samples'] = int(np.count_nonzero(span < 0.0))
        peak = float(np.max(span))
        out['released_to_absorbed'] = (
            _opt((peak - float(energy[ex])) / peak) if ex is not None and peak > 0 else None)
        engaged = np.flatnonzero((passivation_force[c:stop] != 0.0) & (pen[c:stop] > 0.0))
        out['first_passivation_position_m'] = (
            float(position[c + int(engaged[0])]) if engaged.size else None)
        index, low = symmetry(pen, force, c, stop)
        out['symmetry_index'] = _opt(index)
        out['release_low_force_fraction'] = _opt(low)
    else:
        for key in ('first_contact_min_energy_j', 'first_contact_negative_energy_samples',
                    'released_to_absorbed', 'first_passivation_position_m', 'symmetry_index',
                    'release_low_force_fraction'):
            out[key] = None
    tail = position[int(0.8 * n):]
    out['late_oscillation_m'] = float(np.max(tail) - np.min(tail))
    out['late_contact_fraction'] = float(np.mean(tail > surface))
    return out
