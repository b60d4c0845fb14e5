#!/usr/bin/env python3
"""Benchmark of Passivator.step (not a test): the controller before the device rules (the
frozen copy test/reference_passivation.py), the current one at q = 0, and the device-aware one,
on the same recorded inputs, alternating in one process; best of ``--repeat``.

    .venv/bin/python test/bench_passivator.py --repeat 7

The inputs are the 2000 samples a device-aware EDCC saw in the sweep's default protocol at
3 kN/m, approach 0.05 m/s (edcc_ros.analysis.stability), timed in process CPU time. Compare the
ratios, not the times: the machine is shared (docs/device-aware.md, "Cost").
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent))

import edcc_ros.analysis.stability as stability  # noqa: E402
from edcc_ros.core.passivation import Guards, Passivator  # noqa: E402
import reference_passivation  # noqa: E402


def record_inputs(protocol: stability.Protocol) -> list[tuple[float, ...]]:
    inputs: list[tuple[float, ...]] = []

    observed: list[float] = []

    class Recording(Passivator):
        # The closed loop calls observe, then control: one step's arguments between them.
        __slots__ = ()

        def observe(self, position: float, applied_force_prev: float) -> float:
            observed[:] = [applied_force_prev]
            return super().observe(position, applied_force_prev)

        def control(self, position: float, velocity: float, surface: float,
                    fc: float) -> float:
            inputs.append((position, velocity, surface, fc, observed[0]))
            return super().control(position, velocity, surface, fc)
    original = stability.Passivator
    stability.Passivator = Recording  # type: ignore[misc]
    try:
        stability.run_case(protocol, 3000.0, 0.0, 'edcc', 0.05)
    finally:
        stability.Passivator = original  # type: ignore[misc]
    return inputs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeat', type=int, default=7)
    args = ap.parse_args()
    p = stability.Protocol()
    inputs = record_inputs(p)
    guards = Guards(p.velocity_threshold, p.passivation_cap)
    common = dict(command_delay=p.delay_samples, max_effort=p.max_force)
    makers = {
        'before (frozen copy)': lambda: reference_passivation.Passivator(
            p.dt, 'edcc', 'dissipative', guards, p.resolution, **common),
        'now, q = 0': lambda: Passivator(p.dt, 'edcc', 'dissipative', guards, p.resolution,
                                         **common),
        'now, device-aware': lambda: Passivator(
            p.dt, 'edcc', 'dissipative', guards, p.resolution, **common,
            encoder_resolution=p.resolution, velocity_cutoff_hz=p.velocity_cutoff_hz),
    }
    best = {name: float('inf') for name in makers}
    for _ in range(args.repeat):
        for name, make in makers.items():
            step = make().step
            # CPU time of this process: a shared machine deschedules it, which wall-clock
            # time would count.
            t0 = time.process_time()
            for a in inputs:
                step(*a)
            best[name] = min(best[name], (time.process_time() - t0) / len(inputs))
    base = best['before (frozen copy)']
    print(f'{len(inputs)} samples, best of {args.repeat}; load average '
          f'{os.getloadavg()[0]:.2f}')
    for name, t in best.items():
        print(f'  {name:22s} {t * 1e6:6.3f} us/step   ratio {t / base:.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
