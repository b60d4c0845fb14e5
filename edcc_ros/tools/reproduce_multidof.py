"""Run the N-DOF scenarios with every passivation method: figures, metrics.json and a table.

For each scenario (``wall_3d_slide``, ``sphere_3d``, ``corner_3d``, ``planar_arm_wall``) and
method (``none``, ``tdpa``, ``edcc_axis``, ``edcc_normal``) it writes into ``--out``

* ``SCENARIO_path.png``: the tool's path (3-D, or planar for the arm), coloured by the
  passivation force's magnitude, one panel per method;
* ``SCENARIO_energy.png``: the joint-space energy over time (whole range, and near zero);
* ``SCENARIO_passivation.png``: the passivation force's normal and tangential components;
* ``metrics.json``: ``{"scenarios": {SCENARIO: {METHOD: {...}}}}``, the fields of
  :mod:`edcc_ros.analysis.multidof`.

Usage: ``reproduce_multidof --out DIR [--scenario NAME ...] [--method NAME ...]
[--no-figures] [--max-damping B] [--max-force F] [--velocity-threshold V] [--stiffness K]
[--prediction velocity|model] [--hand-damping B] [--joint-max-force T] [--stiff]
[--held-out COUNT [--seed S]]``

It prints the table of docs/multidof.md and a summary per method (passive runs, worst
minimum energy, braking work against TDPA's). ``--held-out`` runs seeded random planes and
corners instead of the four scenarios: the check of the constants on runs they were not
chosen on. ``--stiff`` runs the scenarios at the stiff settings
(:func:`~edcc_ros.core.multidof_scenarios.stiff_settings`: no actuator limit, the hand's
damper down to the least with which the hand model feeds no energy in), where ``none``
diverges; ``metrics.json`` then says ``"settings": "stiff"``. The other overrides apply on
top.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path
import sys
from typing import Any, Sequence

from edcc_ros.analysis.multidof import ENERGY_TOLERANCE, nd_metrics
from edcc_ros.api.multidof import write_nd_figures
from edcc_ros.api.plotting import format_value
from edcc_ros.core.multidof import nd_method_names, PREDICTIONS
from edcc_ros.core.multidof_scenarios import (get_nd_scenario, held_out_scenarios,
                                              NDOF_SCENARIOS, NdScenario, simulate_nd,
                                              stiff_settings)

COLUMNS = (('min_energy_j', 'min E [J]'), ('energy_below_tolerance_samples', 'E<-1e-4'),
           ('peak_passivation_force_n', 'peak norm F_d [N]'),
           ('tangential_braking_work_j', 'W_t [J]'), ('normal_passivation_work_j', 'W_n [J]'),
           ('slide_distance_m', 'slid [m]'), ('max_depth_m', 'max p [m]'),
           ('normal_oscillation_m', 'osc [m]'), ('contact_losses', 'losses'),
           ('symmetry_index', 'asym'), ('generated_power_w', 'gen [W]'),
           ('diverged', 'diverged'))


def table(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    """A Markdown table of the metrics (the one docs/multidof.md shows)."""
    head = ['scenario', 'method'] + [label for _, label in COLUMNS]
    rows = [head, ['---'] * len(head)]
    for scen, by_method in metrics.items():
        for method, m in by_method.items():
            rows.append([scen, method] + [format_value(m.get(key), 3) for key, _ in COLUMNS])
    return '\n'.join('| ' + ' | '.join(r) + ' |' for r in rows)


def summary(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Per method, over every scenario run: how many stayed passive (E >= -1e-4 J) and
    bounded, the worst minimum energy, and the largest |W_t| over TDPA's where both ran."""
    methods = list(dict.fromkeys(m for by in metrics.values() for m in by))
    head = ['method', 'runs', 'E >= -1e-4 J', 'worst min E [J]', 'diverged',
            'max abs W_t / W_t(tdpa)']
    rows = [head, ['---'] * len(head)]
    for method in methods:
        ms = [by[method] for by in metrics.values() if method in by]
        ratios = [abs(by[method]['tangential_braking_work_j'])
                  / by['tdpa']['tangential_braking_work_j']
                  for by in metrics.values() if method in by and 'tdpa' in by
                  and by['tdpa'].get('tangential_braking_work_j', 0.0) > 0.0]
        rows.append([method, str(len(ms)),
                     str(sum(m['min_energy_j'] >= -ENERGY_TOLERANCE for m in ms)),
                     format_value(min(m['min_energy_j'] for m in ms), 3),
                     str(sum(bool(m['diverged']) for m in ms)),
                     format_value(max(ratios), 3) if ratios else '-'])
    return '\n'.join('| ' + ' | '.join(r) + ' |' for r in rows)


def configure(sc: NdScenario, max_damping: float | None = None,
              stiffness: float | None = None, velocity_threshold: float | None = None,
              hand_damping: float | None = None, max_force: float | None = None,
              joint_max_force: float | None = None,
              resolution: float | None = None) -> NdScenario:
    """``sc`` with the command line's overrides (None keeps the scenario's value)."""
    if joint_max_force is not None and sc.joint_guards is not None:
        sc = replace(sc, joint_guards=replace(sc.joint_guards, max_force=joint_max_force))
    guards = sc.guards
    if max_force is not None:
        guards = replace(guards, max_force=max_force)
    if max_damping is not None:
        guards = replace(guards, max_damping=max_damping)
    if velocity_threshold is not None:
        guards = replace(guards, velocity_threshold=velocity_threshold)
    sc = replace(sc, guards=guards)
    if stiffness is not None:
        sc = replace(sc, environment_params={**sc.environment_params, 'stiffness': stiffness})
    if hand_damping is not None:
        sc = replace(sc, hand_damping=hand_damping)
    if resolution is not None:
        sc = replace(sc, device_params={**sc.device_params, 'resolution': resolution})
    return sc


def run(out: Path, scenarios: Sequence[str], methods: Sequence[str],
        figures: bool = True, max_damping: float | None = None,
        stiffness: float | None = None,
        velocity_threshold: float | None = None, prediction: str | None = None,
        hand_damping: float | None = None, held_out: int = 0,
        seed: int = 0, max_force: float | None = None, stiff: bool = False,
        joint_max_force: float | None = None, command_delay: int = 0,
        resolution: float | None = None) -> dict[str, Any]:
    """Run ``scenarios`` (or, with ``held_out`` > 0, that many held-out scenarios drawn
    with ``seed`` instead) with ``methods``, at the stiff settings if ``stiff``; write
    figures and metrics.json into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    chosen = (held_out_scenarios(held_out, seed) if held_out
              else [get_nd_scenario(name) for name in scenarios])
    if stiff:
        chosen = [stiff_settings(sc) for sc in chosen]
    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for i, base in enumerate(chosen):
        name = base.name
        print(f'[{i + 1}/{len(chosen)}] {name}', file=sys.stderr, flush=True)
        sc = configure(base, max_damping, stiffness, velocity_threshold, hand_damping,
                       max_force, joint_max_force, resolution)
        runs = {m: simulate_nd(sc, m, prediction=prediction, command_delay=command_delay)
                for m in methods}
        metrics[name] = {m: nd_metrics(tr) for m, tr in runs.items()}
        if figures:
            write_nd_figures(out, name, runs)
    doc: dict[str, Any] = {'scenarios': metrics}
    if stiff:
        doc['settings'] = 'stiff'
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2, sort_keys=True) + '\n')
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='reproduce_multidof', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, required=True, help='output directory')
    ap.add_argument('--scenario', action='append', choices=tuple(NDOF_SCENARIOS),
                    help='scenario(s) to run (default: all)')
    ap.add_argument('--method', action='append', choices=nd_method_names(),
                    help='method(s) to compare (default: all)')
    ap.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    ap.add_argument('--max-damping', type=float, default=None, metavar='N*s/m',
                    help='override the task-space damping cap of every scenario (> 0; '
                    'inf for none)')
    ap.add_argument('--max-force', type=float, default=None, metavar='N',
                    help='override the task-space force cap of every scenario (> 0; inf for '
                    'none)')
    ap.add_argument('--velocity-threshold', type=float, default=None, metavar='m/s',
                    help='override the task-space velocity threshold of every scenario '
                    '(>= 0, finite)')
    ap.add_argument('--stiffness', type=float, default=None, metavar='N/m',
                    help="override every scenario's wall stiffness (>= 0, finite)")
    ap.add_argument('--prediction', choices=PREDICTIONS, default=None,
                    help="override every scenario's prediction (velocity: eq. 8, the "
                    'controller before the model prediction)')
    ap.add_argument('--hand-damping', type=float, default=None, metavar='N*s/m',
                    help="override every scenario's hand damper (>= 0, finite)")
    ap.add_argument('--joint-max-force', type=float, default=None, metavar='N*m',
                    help="override the joint-space force cap of the arm's tdpa and edcc_axis "
                    '(> 0; inf for none)')
    ap.add_argument('--stiff', action='store_true',
                    help='run at the stiff settings: no actuator limit and the least hand '
                    'damping with which the hand model feeds no energy in (docs/multidof.md)')
    ap.add_argument('--held-out', type=int, default=0, metavar='COUNT',
                    help='instead of the scenarios, COUNT held-out planes and corners with '
                    'seeded random normals, stiffnesses and slide speeds (1..10000)')
    ap.add_argument('--seed', type=int, default=0, help='seed of --held-out')
    ap.add_argument('--command-delay', type=int, default=0, metavar='D',
                    help='the force of sample k acts over [k+D, k+D+1] (timed commands, all '
                    'in time) and the controller predicts across D (0..100)')
    ap.add_argument('--resolution', type=float, default=None, metavar='m',
                    help="override every scenario's encoder resolution (>= 0, finite; the "
                    'arm: rad)')
    args = ap.parse_args(argv)
    if not 0 <= args.command_delay <= 100:
        ap.error(f'--command-delay must be 0..100, got {args.command_delay!r}')
    for flag, value in (('--max-damping', args.max_damping), ('--max-force', args.max_force),
                        ('--joint-max-force', args.joint_max_force)):
        if value is not None and not value > 0.0:
            ap.error(f'{flag} must be > 0, got {value!r}')
    if args.velocity_threshold is not None and not 0.0 <= args.velocity_threshold < float('inf'):
        ap.error(f'--velocity-threshold must be finite and >= 0, got {args.velocity_threshold!r}')
    for flag, value in (('--stiffness', args.stiffness), ('--hand-damping', args.hand_damping),
                        ('--resolution', args.resolution)):
        if value is not None and not 0.0 <= value < float('inf'):
            ap.error(f'{flag} must be finite and >= 0, got {value!r}')
    if not 0 <= args.held_out <= 10_000:
        ap.error(f'--held-out must be 0..10000, got {args.held_out!r}')
    scenarios = args.scenario or list(NDOF_SCENARIOS)
    methods = args.method or list(nd_method_names())
    doc = run(args.out, scenarios, methods, figures=not args.no_figures,
              max_damping=args.max_damping, stiffness=args.stiffness,
              velocity_threshold=args.velocity_threshold, prediction=args.prediction,
              hand_damping=args.hand_damping, held_out=args.held_out, seed=args.seed,
              max_force=args.max_force, stiff=args.stiff,
              joint_max_force=args.joint_max_force, command_delay=args.command_delay,
              resolution=args.resolution)
    print(table(doc['scenarios']))
    print()
    print(summary(doc['scenarios']))
    print(f'\nwrote {args.out}/metrics.json' + ('' if args.no_figures else ' and figures'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
