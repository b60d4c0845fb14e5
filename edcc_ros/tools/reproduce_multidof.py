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
[--no-figures] [--max-damping B] [--velocity-threshold V] [--stiffness K]``
"""

from __future__ import annotations

import argparse
from dataclasses import replace
import json
from pathlib import Path
import sys
from typing import Any, Sequence

from edcc_ros.analysis.multidof import nd_metrics
from edcc_ros.api.multidof import write_nd_figures
from edcc_ros.api.plotting import format_value
from edcc_ros.core.multidof import NDOF_METHODS
from edcc_ros.core.multidof_scenarios import get_nd_scenario, NDOF_SCENARIOS, simulate_nd

COLUMNS = (('min_energy_j', 'min E [J]'), ('energy_below_tolerance_samples', 'E<-1e-4'),
           ('peak_passivation_force_n', 'peak norm F_d [N]'),
           ('tangential_braking_work_j', 'W_t [J]'), ('normal_passivation_work_j', 'W_n [J]'),
           ('slide_distance_m', 'slid [m]'), ('max_depth_m', 'max p [m]'),
           ('normal_oscillation_m', 'osc [m]'), ('contact_losses', 'losses'),
           ('symmetry_index', 'asym'), ('diverged', 'diverged'))


def table(metrics: dict[str, dict[str, dict[str, Any]]]) -> str:
    """A Markdown table of the metrics (the one docs/multidof.md shows)."""
    head = ['scenario', 'method'] + [label for _, label in COLUMNS]
    rows = [head, ['---'] * len(head)]
    for scen, by_method in metrics.items():
        for method, m in by_method.items():
            rows.append([scen, method] + [format_value(m.get(key), 3) for key, _ in COLUMNS])
    return '\n'.join('| ' + ' | '.join(r) + ' |' for r in rows)


def run(out: Path, scenarios: Sequence[str], methods: Sequence[str],
        figures: bool = True, max_damping: float | None = None,
        stiffness: float | None = None,
        velocity_threshold: float | None = None) -> dict[str, Any]:
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, dict[str, dict[str, Any]]] = {}
    for i, name in enumerate(scenarios):
        print(f'[{i + 1}/{len(scenarios)}] {name}', file=sys.stderr, flush=True)
        sc = get_nd_scenario(name)
        if max_damping is not None:
            sc = replace(sc, guards=replace(sc.guards, max_damping=max_damping))
        if velocity_threshold is not None:
            sc = replace(sc, guards=replace(sc.guards, velocity_threshold=velocity_threshold))
        if stiffness is not None:
            sc = replace(sc, environment_params={**sc.environment_params,
                                                 'stiffness': stiffness})
        runs = {m: simulate_nd(sc, m) for m in methods}
        metrics[name] = {m: nd_metrics(tr) for m, tr in runs.items()}
        if figures:
            write_nd_figures(out, name, runs)
    doc = {'scenarios': metrics}
    (out / 'metrics.json').write_text(json.dumps(doc, indent=2, sort_keys=True) + '\n')
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='reproduce_multidof', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, required=True, help='output directory')
    ap.add_argument('--scenario', action='append', choices=tuple(NDOF_SCENARIOS),
                    help='scenario(s) to run (default: all)')
    ap.add_argument('--method', action='append', choices=NDOF_METHODS,
                    help='method(s) to compare (default: all)')
    ap.add_argument('--no-figures', action='store_true', help='write metrics.json only')
    ap.add_argument('--max-damping', type=float, default=None, metavar='N*s/m',
                    help='override the task-space damping cap of every scenario (> 0; '
                    'inf for none): the scan of docs/multidof.md, "Guards"')
    ap.add_argument('--velocity-threshold', type=float, default=None, metavar='m/s',
                    help='override the task-space velocity threshold of every scenario '
                    '(>= 0, finite)')
    ap.add_argument('--stiffness', type=float, default=None, metavar='N/m',
                    help="override every scenario's wall stiffness (>= 0, finite)")
    args = ap.parse_args(argv)
    if args.max_damping is not None and not args.max_damping > 0.0:
        ap.error(f'--max-damping must be > 0, got {args.max_damping!r}')
    if args.velocity_threshold is not None and not 0.0 <= args.velocity_threshold < float('inf'):
        ap.error(f'--velocity-threshold must be finite and >= 0, got {args.velocity_threshold!r}')
    if args.stiffness is not None and not 0.0 <= args.stiffness < float('inf'):
        ap.error(f'--stiffness must be finite and >= 0, got {args.stiffness!r}')
    scenarios = args.scenario or list(NDOF_SCENARIOS)
    methods = args.method or list(NDOF_METHODS)
    doc = run(args.out, scenarios, methods, figures=not args.no_figures,
              max_damping=args.max_damping, stiffness=args.stiffness,
              velocity_threshold=args.velocity_threshold)
    print(table(doc['scenarios']))
    print(f'\nwrote {args.out}/metrics.json' + ('' if args.no_figures else ' and figures'))
    return 0


if __name__ == '__main__':
    sys.exit(main())
