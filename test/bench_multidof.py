#!/usr/bin/env python3
"""Benchmark of MultiDofPassivator.step (not a test): every N-DOF method on the inputs the
controller saw in ``wall_3d_slide``, and the hot path's 3-vector arithmetic in plain floats
against numpy, alternating in one process; best of ``--repeat``, process CPU time.

    .venv/bin/python test/bench_multidof.py --repeat 5

Compare the ratios, not the times: the machine is shared (docs/multidof.md, "Hot path").
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from edcc_ros.core.multidof import MultiDofPassivator, NDOF_METHODS, PREDICTIONS
import edcc_ros.core.multidof_scenarios as scenarios


def record_inputs() -> list[tuple[Any, ...]]:
    inputs: list[tuple[Any, ...]] = []

    class Recording(MultiDofPassivator):
        def step(self, *args: Any) -> list[float]:
            inputs.append(tuple(_copy(a) for a in args))
            return super().step(*args)
    original = getattr(scenarios, 'MultiDofPassivator')
    setattr(scenarios, 'MultiDofPassivator', Recording)
    try:
        scenarios.simulate_nd(scenarios.get_nd_scenario('wall_3d_slide'), 'edcc_normal')
    finally:
        setattr(scenarios, 'MultiDofPassivator', original)
    return inputs


def _copy(a: Any) -> Any:
    if isinstance(a, list):
        return [_copy(x) for x in a]
    return a


def time_method(method: str, inputs: list[tuple[Any, ...]],
                prediction: str = 'velocity') -> float:
    pas = MultiDofPassivator(1e-3, 3, method, faces=1, inertia=(0.2, 0.2, 0.2),
                             prediction=prediction)
    t0 = time.process_time()
    for args in inputs:
        pas.step(*args)
    return (time.process_time() - t0) / len(inputs)


def time_dots(vectors: list[tuple[list[float], list[float]]], use_numpy: bool) -> float:
    if use_numpy:
        arrays = [(np.array(a), np.array(b)) for a, b in vectors]
        t0 = time.process_time()
        for u, w in arrays:
            float(u @ w)
        return (time.process_time() - t0) / len(arrays)
    t0 = time.process_time()
    for a, b in vectors:
        s = 0.0
        for j in range(3):
            s += a[j] * b[j]
    return (time.process_time() - t0) / len(vectors)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=5)
    args = ap.parse_args()
    inputs = record_inputs()
    vectors = [(list(a[1]), list(a[2])) for a in inputs]
    best: dict[str, float] = {}
    for _ in range(args.repeat):
        for method in NDOF_METHODS:
            for prediction in PREDICTIONS:
                name = f'{method} {prediction}'
                best[name] = min(best.get(name, 1.0), time_method(method, inputs, prediction))
        for name, flag in (('dot3 plain floats', False), ('dot3 numpy', True)):
            best[name] = min(best.get(name, 1.0), time_dots(vectors, flag))
    print(f'{len(inputs)} samples, best of {args.repeat}, load {os.getloadavg()[0]:.2f}')
    for name, t in best.items():
        print(f'  {name:22s} {t * 1e6:7.2f} us/step')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
