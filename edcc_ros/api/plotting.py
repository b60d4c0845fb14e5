"""Figures in the style of the paper, shared by ``reproduce_paper`` and ``analyze_bag``.

Each function takes a list of :class:`Curve` (one per method or bag) and draws them on one
axis, so any set of runs can be compared. Matplotlib is imported lazily with the Agg backend:
no display is needed.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

COLORS = {'none': '#7f7f7f', 'tdpa': '#d62728', 'edcc': '#1f77b4'}


@dataclass
class Curve:
    """One run's samples, SI units; ``fine_*`` optionally sample within each interval."""

    label: str
    time: np.ndarray
    position: np.ndarray
    force: np.ndarray
    energy: np.ndarray
    passivation_force: np.ndarray
    surface: float
    unit: str = 'm'
    color: str | None = None
    fine_position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fine_force: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _units(unit: str) -> tuple[str, str, str]:
    """(position unit, force unit, stiffness unit)."""
    return ('rad', 'N·m', 'N·m/rad') if unit == 'rad' else ('m', 'N', 'N/m')


def _style(c: Curve) -> dict[str, Any]:
    return {'color': c.color or COLORS.get(c.label.split()[0]), 'label': c.label, 'lw': 1.0}


def position_force(ax: Any, curves: Sequence[Curve]) -> None:
    for c in curves:
        ax.plot(c.position, c.force, marker='.', ms=2, **_style(c))
    pu, fu, _ = _units(curves[0].unit)
    ax.axvline(curves[0].surface, color='k', ls=':', lw=0.8)
    ax.set(xlabel=f'position [{pu}]', ylabel=f'force f [{fu}]', title='position-force')


def position_energy(ax: Any, curves: Sequence[Curve]) -> None:
    for c in curves:
        ax.plot(c.position, c.energy, marker='.', ms=2, **_style(c))
    pu, _, _ = _units(curves[0].unit)
    ax.axhline(0.0, color='k', ls=':', lw=0.8)
    ax.set(xlabel=f'position [{pu}]', ylabel='energy E [J]', title='position-energy')


def stiffness_profile(ax: Any, curves: Sequence[Curve]) -> None:
    """Discrete control force over continuous penetration (paper Figs. 4 and 9)."""
    values: list[np.ndarray] = []
    for c in curves:
        pos, force = ((c.fine_position, c.fine_force) if c.fine_position.size
                      else (c.position, c.force))
        pen = pos - c.surface
        # Very small penetrations make f/p meaningless (the sample before contact).
        mask = pen > 0.02 * max(float(np.max(pen)), 1e-12)
        ax.plot(pos[mask], force[mask] / pen[mask], marker='.', ms=1, ls='none',
                color=_style(c)['color'], label=c.label)
        values.append(force[mask] / pen[mask])
    pu, _, su = _units(curves[0].unit)
    ax.set(xlabel=f'position [{pu}]', ylabel=f'stiffness f/p [{su}]', title='stiffness profile')
    if values and any(v.size for v in values):
        # Spikes where a capped f_d meets a tiny penetration would flatten every other curve.
        lo, hi = np.percentile(np.concatenate(values), [1.0, 99.0])
        span = max(hi - lo, 1e-9)
        ax.set_ylim(lo - 0.2 * span, hi + 0.2 * span)


def position_time(ax: Any, curves: Sequence[Curve]) -> None:
    for c in curves:
        ax.plot(c.time, c.position, **_style(c))
    pu, _, _ = _units(curves[0].unit)
    ax.axhline(curves[0].surface, color='k', ls=':', lw=0.8)
    ax.set(xlabel='time [s]', ylabel=f'position [{pu}]', title='position over time')


def passivation_time(ax: Any, curves: Sequence[Curve]) -> None:
    for c in curves:
        ax.plot(c.time, c.passivation_force, **_style(c))
    _, fu, _ = _units(curves[0].unit)
    ax.set(xlabel='time [s]', ylabel=f'passivation force f_d [{fu}]',
           title='passivation force over time')


PANELS: dict[str, Callable[[Any, Sequence[Curve]], None]] = {
    'position_force': position_force,
    'position_energy': position_energy,
    'stiffness': stiffness_profile,
    'position_time': position_time,
    'passivation_time': passivation_time,
}


def format_value(v: Any, digits: int = 4) -> str:
    """A table cell: '-' for None, yes/no for booleans, ``digits`` significant figures."""
    if v is None:
        return '-'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        return f'{v:.{digits}g}' if math.isfinite(v) else str(v)
    return str(v)


def overview_and_timeline(out: Path, scenario: str, spatial: Sequence[Curve],
                          timeline: Sequence[Curve], title: str) -> list[Path]:
    """The two per-scenario figures: the first press and release, and the run over time."""
    return [
        figure(out / f'{scenario}_overview.png', spatial,
               ('position_force', 'position_energy', 'stiffness'), f'{scenario}: {title}'),
        figure(out / f'{scenario}_timeline.png', timeline,
               ('position_time', 'passivation_time'), f'{scenario}: over time'),
    ]


def figure(path: Path, curves: Sequence[Curve], panels: Sequence[str], title: str,
           xlim: tuple[float, float] | None = None) -> Path:
    """Write a PNG with one subplot per panel name, every curve overlaid in each."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    n = len(panels)
    cols = 2 if n > 1 else 1
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 4.0 * rows), squeeze=False)
    for ax, name in zip(axes.flat, panels):
        PANELS[name](ax, curves)
        if xlim is not None and name != 'position_time' and name != 'passivation_time':
            ax.set_xlim(*xlim)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
