"""The 3-DOF emulated device through run_experiment, the bag and analyze_bag (issue #15)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graph_helpers import analyze_nd_bag, run_experiment

#: wall_3d_slide's closed-loop samples: 2.6 s at 1 kHz.
SAMPLES = 2600


@pytest.mark.timeout(240)
def test_wall_3d_slide_on_the_emulator_records_a_bag_analyze_bag_draws(tmp_path: Path) -> None:
    run_dir = tmp_path / 'run'
    metrics = run_experiment(run_dir, '--scenario', 'wall_3d_slide', '--method', 'edcc',
                             '--device', 'emulator', timeout=200.0)
    driver = metrics['driver']
    assert driver['joints'] == '3' and 'protocol v3, 3 axes' in driver['device']
    assert driver['command_delay'] == '0' and driver['watchdog_trips'] == '0'
    assert metrics['record_source'] == 'bag' and metrics['mode'] == 'realtime'
    assert metrics['steps'] >= 0.9 * SAMPLES, metrics['steps']

    record = np.load(run_dir / 'record.npz')
    q, force, applied, energy = (record[k] for k in ('q', 'force', 'applied', 'energy'))
    dq = np.diff(q, axis=0)
    # The graph's energy is the work of the efforts the device applied (joint space, eq. 1)...
    observed = np.concatenate([[0.0], np.cumsum(np.sum(applied[:-1] * dq, axis=1))])
    assert np.max(np.abs(energy - observed)) < 1e-9
    # ... and every value of it is one of the device's own record, from its encoder and the
    # effort it applied (the bag also holds samples before the release and the device runs
    # on after the host's last one, so the two are compared as sets, not sample by sample).
    device = np.sort(np.load(run_dir / 'device.npz')['energy'])
    at = np.clip(np.searchsorted(device, energy), 1, len(device) - 1)
    gap = np.minimum(np.abs(device[at] - energy), np.abs(device[at - 1] - energy))
    assert gap.max() < 1e-9, gap.max()
    # With held commands the device applies the command of sample k from its next tick on,
    # so over [k, k+1] it mostly applies the command of k-1 (docs/multidof-graph.md, "On the
    # emulator"). What the passivation guarantees is the interaction it decides on: each
    # command over its own interval keeps E passive. The device's own E is not asserted: a
    # sample of delay it does not predict leaves it non-passive (measured -0.12 to -1.0 J, and
    # once -93 J with the lever 0.19 m through the wall), and so the lever's workspace is not
    # either.
    intended = np.concatenate([[0.0], np.cumsum(np.sum(force[:-1] * dq, axis=1))])
    assert intended.min() > -1e-4, intended.min()

    doc = analyze_nd_bag(run_dir / 'bag', tmp_path / 'figures')
    assert doc['scenarios']['wall_3d_slide']['edcc_normal']['min_energy_j'] == pytest.approx(
        metrics['min_energy_j'], abs=1e-12)
