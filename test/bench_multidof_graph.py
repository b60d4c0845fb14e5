"""Per-sample cost of the N-DOF node stages (a benchmark, not a test).

``NdPassivationStage`` runs one switchable controller, which also keeps the memories of the
methods not applied up to date (so that a switch keeps energy and memories); this compares it
with a controller that is not switchable, and times the environment's stage. Usage:
``.venv/bin/python test/bench_multidof_graph.py``.
"""

from __future__ import annotations

import time
from typing import Callable

from edcc_ros.core.multidof import MultiDofPassivator
from edcc_ros.core.multidof_graph import (joint_reference, make_kinematics, NdEnvironmentStage,
                                          NdPassivationStage)
from edcc_ros.core.multidof_scenarios import get_nd_scenario


def main(samples: int = 20000) -> None:
    sc = get_nd_scenario('wall_3d_slide')
    env = sc.make_environment()
    kin = make_kinematics('cartesian', 3)
    stage = NdEnvironmentStage(kin, env, joint_reference(kin, env, sc.start))
    every = NdPassivationStage(1e-3, 3, 1, 'edcc', guards=sc.guards)
    tdpa = NdPassivationStage(1e-3, 3, 1, 'tdpa', guards=sc.guards)
    one = MultiDofPassivator(1e-3, 3, 'edcc_normal', guards=sc.guards)
    q, qd, applied = [0.1, 0.05, 0.1], [0.01, 0.0, -0.01], [0.0] * 3
    stage.evaluate(q, qd)
    depth, grad = [stage.contact[0]], [stage.contact[2:5]]
    cases: tuple[tuple[str, Callable[[], object]], ...] = (
        ('environment stage', lambda: stage.evaluate(q, qd)),
        ('passivation stage, edcc_normal applied',
         lambda: every.step(q, qd, stage.fc, applied, stage.reference, stage.contact)),
        ('passivation stage, tdpa applied',
         lambda: tdpa.step(q, qd, stage.fc, applied, stage.reference, stage.contact)),
        ('one MultiDofPassivator, edcc_normal',
         lambda: one.step(q, qd, stage.fc, applied, stage.reference, depth, grad)))
    for name, fn in cases:
        t = time.perf_counter()
        for _ in range(samples):
            q[0] += 1e-7
            fn()
        print(f'{name}: {(time.perf_counter() - t) / samples * 1e6:.1f} us/sample')


if __name__ == '__main__':
    main()
