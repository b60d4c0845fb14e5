"""``make demo``: the paper's simulations, then EDCC and TDPA through the ROS graph.

1. ``reproduce_paper`` into ``OUT/paper`` (Figs. 1-6, metrics.json);
2. the simulated graph (three processes, lockstep) on ``--scenario`` with TDPA and with EDCC,
   into ``OUT/graph/<method>``;
3. comparison figures of the two graph runs into ``OUT/graph``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
from typing import Sequence

from edcc_ros.core.records import RunRecord
from edcc_ros.core.scenarios import get_scenario, SCENARIOS


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog='demo', description=__doc__.splitlines()[0])
    ap.add_argument('--out', type=Path, default=Path('out'))
    ap.add_argument('--scenario', default='wall_800', choices=tuple(SCENARIOS))
    args = ap.parse_args(argv)
    from edcc_ros.tools import reproduce_paper, run_experiment
    from edcc_ros.tools.plotting import comparison_figures, curve_from_record

    print('== 1/3 reproduce_paper', flush=True)
    reproduce_paper.main(['--out', str(args.out / 'paper')])
    records = []
    for i, method in enumerate(('tdpa', 'edcc')):
        print(f'== 2/3 graph: {args.scenario} with {method} (lockstep, 3 processes)',
              flush=True)
        run_dir = args.out / 'graph' / method
        run_experiment.main(['--scenario', args.scenario, '--method', method, '--out',
                             str(run_dir), '--quiet'])
        records.append((method, RunRecord.load(run_dir / 'record.npz')))
    sc = get_scenario(args.scenario)
    curves = [curve_from_record(m, r, sc.surface, sc.unit) for m, r in records]
    figs = comparison_figures(args.out / 'graph', curves,
                              f'{args.scenario} through the ROS graph: TDPA vs EDCC')
    print('== 3/3 figures')
    for f in figs:
        print(f'  {f}')
    print(f'  {args.out}/paper/*.png, {args.out}/paper/metrics.json')
    summary = {m: json.loads((args.out / 'graph' / m / 'metrics.json').read_text())
               for m in ('tdpa', 'edcc')}
    (args.out / 'graph' / 'metrics.json').write_text(json.dumps(
        {'scenarios': {args.scenario: {m: d['scenarios'][args.scenario][m]
                                       for m, d in summary.items()}}}, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
