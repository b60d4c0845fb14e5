"""The paper's Section III simulations, and Section IV's on the simulated device (pure).

:func:`reproduce` runs them and writes ``metrics.json`` and the figures (Figs. 1-9,
:data:`PAPER_FIGURES`); :func:`trajectory_metrics` is the metrics.json entry of one run, which
the graph's tests compare with.
"""

from __future__ import annotations

import json
from pathlib import Path
import sys
from typing import Any, Sequence

from edcc_ros.api.plotting import Curve, figure, overview_and_timeline
from edcc_ros.analysis.metrics import compute_metrics, first_contact_span
from edcc_ros.core.scenarios import get_scenario, PAPER_SCENARIOS
from edcc_ros.core.simulation import simulate, Trajectory

#: The methods the paper compares.
METHODS = ('none', 'tdpa', 'edcc')
FINE = 10  # points per sample for the continuous-penetration stiffness profile

#: file name -> (scenario, panels, title, spatial x-range or None): the paper's Figs. 1-6.
PAPER_FIGURES = {
    'fig1_wall_800_force_energy.png': (
        'wall_800', ('position_force', 'position_energy'),
        'Fig. 1: 800 N/m wall, position-force and position-energy', (0.095, None)),
    'fig2_wall_18k_energy.png': (
        'wall_18k', ('position_energy',), 'Fig. 2: 18 kN/m wall, position-energy',
        (0.097, None)),
    'fig3_wall_130k_position.png': (
        'wall_130k_damped', ('position_time',),
        'Fig. 3: 130 kN/m, 0.09 N·s/m wall, position over time', None),
    'fig4_wall_800_stiffness.png': (
        'wall_800', ('stiffness',), 'Fig. 4: 800 N/m wall, stiffness profile', None),
    'fig5_cubic_force.png': (
        'cubic', ('position_force',), 'Fig. 5: cubic wall 80000 p^3, position-force', None),
    'fig6_sinusoid_force.png': (
        'sinusoid', ('position_force', 'position_energy'),
        'Fig. 6: sinusoidal wall 800 p sin(200 p), position-force', None),
    # Section IV, on the simulated device (the paper shows hardware here).
    'fig7_pendulum_energy.png': (
        'pendulum', ('position_energy', 'position_time'),
        'Fig. 7 (simulated): pendulum onto a 50 N·m/rad wall, position-energy', None),
    'fig8_prolonged_energy.png': (
        'prolonged', ('position_energy', 'passivation_time'),
        'Fig. 8 (simulated): 30 s prolonged interaction, position-energy', None),
    'fig9_prolonged_stiffness.png': (
        'prolonged', ('stiffness',),
        'Fig. 9 (simulated): 30 s prolonged interaction, stiffness profile', None),
}

#: Section IV scenarios, run on the simulated device.
SECTION_IV = ('pendulum', 'prolonged')
#: Every scenario the paper shows: the five of Section III, then Section IV's.
ALL_SCENARIOS = PAPER_SCENARIOS + SECTION_IV
#: Scenarios whose spatial figures show the whole run, not only the first interaction.
WHOLE_RUN = ('pendulum', 'prolonged')


def trajectory_metrics(tr: Trajectory) -> dict[str, Any]:
    """The metrics.json entry of one simulated run, plus its guard counters."""
    m = compute_metrics(tr.position, tr.applied_force, tr.passivation_force, tr.energy,
                        tr.surface, tr.diverged)
    m['velocity_guard_engaged'] = tr.counters['velocity_guard']
    m['force_guard_engaged'] = tr.counters['force_guard']
    m['memory_entries'] = tr.memory_entries
    return m


def first_interaction(tr: Trajectory, margin: int = 30) -> slice:
    """Samples up to shortly after the first exit: the single press and release the paper
    plots in its spatial figures."""
    _, ex = first_contact_span(tr.position - tr.surface)
    return slice(0, tr.steps if ex is None else min(tr.steps, ex + margin))


def curve(tr: Trajectory, spatial: bool) -> Curve:
    """The samples of ``tr`` a figure draws (``spatial``: the first interaction only)."""
    s = (first_interaction(tr) if spatial and tr.scenario not in WHOLE_RUN
         else slice(0, tr.steps))
    fs = slice(s.start * FINE, s.stop * FINE)
    return Curve(label=tr.method, time=tr.time[s], position=tr.position[s],
                 force=tr.applied_force[s], energy=tr.energy[s],
                 passivation_force=tr.passivation_force[s], surface=tr.surface, unit=tr.unit,
                 fine_position=tr.fine_position[fs], fine_force=tr.fine_force[fs])


def write_figures(out: Path, runs: dict[str, dict[str, Trajectory]]) -> list[Path]:
    """The paper's figures of ``runs`` (``{scenario: {method: run}}``), and two per scenario."""
    written = []
    for name, (scen, panels, title, xlim) in PAPER_FIGURES.items():
        if scen not in runs:
            continue
        spatial = panels != ('position_time',)
        curves = [curve(tr, spatial) for tr in runs[scen].values()]
        lim = None
        if xlim is not None:
            hi = max(float(c.position.max()) for c in curves)
            lim = (xlim[0], hi + 0.05 * (hi - xlim[0]))
        written.append(figure(out / name, curves, panels, title, lim))
    for scen, by_method in runs.items():
        curves = [curve(tr, True) for tr in by_method.values()]
        timeline = [curve(tr, False) for tr in by_method.values()]
        written += overview_and_timeline(out, scen, curves, timeline,
                                         get_scenario(scen).description)
    return written


def reproduce(*, out: Path, scenarios: Sequence[str] = ALL_SCENARIOS,
              methods: Sequence[str] = METHODS, figures: bool = True) -> dict[str, Any]:
    """Simulate each of ``scenarios`` with each of ``methods``; write ``out/metrics.json``
    (and, with ``figures``, the figures); return the metrics document. Progress on stderr."""
    out.mkdir(parents=True, exist_ok=True)
    runs: dict[str, dict[str, Trajectory]] = {}
    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for i, scen in enumerate(scenarios):
        print(f'[{i + 1}/{len(scenarios)}] {scen}', file=sys.stderr, flush=True)
        sc = get_scenario(scen)
        runs[scen] = {}
        metrics[scen] = {}
        for method in methods:
            tr = simulate(sc, method, fine=FINE if figures else 0)
            runs[scen][method] = tr
            metrics[scen][method] = trajectory_metrics(tr)
    doc = {'scenarios': metrics}
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2, sort_keys=True) + '\n')
    if figures:
        write_figures(out, runs)
    return doc
