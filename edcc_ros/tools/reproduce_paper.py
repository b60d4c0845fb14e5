"""Reproduce the paper's Section III simulations: figures, metrics.json and a summary table.

Also runs the Section IV experiments on the simulated device (``pendulum``, ``prolonged``),
as Figs. 7-9.

Usage: ``reproduce_paper --out DIR [--scenario NAME ...] [--method NAME ...]``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time
from typing import Any, Sequence

from edcc_ros.analysis.metrics import compute_metrics, first_contact_span
from edcc_ros.core.scenarios import get_scenario, PAPER_SCENARIOS
from edcc_ros.core.simulation import simulate, Trajectory
from edcc_ros.tools.plotting import Curve, figure, format_value, overview_and_timeline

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

#: Section IV scenarios, run on the simulated device with ``--section-iv`` (the default).
SECTION_IV = ('pendulum', 'prolonged')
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
    s = (first_interaction(tr) if spatial and tr.scenario not in WHOLE_RUN
         else slice(0, tr.steps))
    fs = slice(s.start * FINE, s.stop * FINE)
    return Curve(label=tr.method, time=tr.time[s], position=tr.position[s],
                 force=tr.applied_force[s], energy=tr.energy[s],
                 passivation_force=tr.passivation_force[s], surface=tr.surface, unit=tr.unit,
                 fine_position=tr.fine_position[fs], fine_force=tr.fine_force[fs])


def write_figures(out: Path, runs: dict[str, dict[str, Trajectory]]) -> list[Path]:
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


COLUMNS = (('max_position_m', 'max x [m]'), ('min_energy_j', 'min E [J]'),
           ('energy_at_first_exit_j', 'E exit [J]'), ('exited_after_first_contact', 'exits'),
           ('peak_passivation_force_n', 'peak f_d [N]'), ('passivation_samples', 'f_d smp'),
           ('symmetry_index', 'asym'), ('diverged', 'diverged'))


def table(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    head = ['scenario', 'method'] + [label for _, label in COLUMNS]
    rows = [head]
    for scen, by_method in metrics.items():
        for method, m in by_method.items():
            rows.append([scen, method] + [format_value(m.get(key)) for key, _ in COLUMNS])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    return '\n'.join('  '.join(cell.ljust(w) for cell, w in zip(r, widths)) for r in rows)


def run(out: Path, scenarios: Sequence[str], methods: Sequence[str],
        figures: bool = True) -> dict[str, Any]:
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


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='reproduce_paper', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, required=True, help='output directory')
    ap.add_argument('--scenario', action='append', choices=PAPER_SCENARIOS + SECTION_IV,
                    help='scenario(s) to run (default: the five of Section III and, '
                    'simulated, the two of Section IV)')
    ap.add_argument('--method', action='append', choices=METHODS,
                    help='method(s) to compare (default: none, tdpa, edcc)')
    ap.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    scenarios = args.scenario or list(PAPER_SCENARIOS + SECTION_IV)
    methods = args.method or list(METHODS)
    doc = run(args.out, scenarios, methods, figures=not args.no_figures)
    print(table(doc['scenarios']))
    print(f'\nwrote {args.out}/metrics.json and figures in {time.monotonic() - t0:.1f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
