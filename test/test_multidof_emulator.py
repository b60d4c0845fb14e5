"""The 3-DOF emulated device through run_experiment, the bag and analyze_bag (issue #15)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graph_helpers import analyze_nd_bag, run_experiment

#: wall_3d_slide's closed-loop samples: 2.6 s at 1 kHz.
SAMPLES = 2600
#: The device driver's and the passivation's command delay on the emulator (timed commands).
DELAY = 2


@pytest.mark.timeout(120)
@pytest.mark.parametrize('method', ['edcc', 'tdpa'])
def test_wall_3d_slide_on_the_emulator_is_passive_with_timed_commands(
        tmp_path: Path, method: str) -> None:
    run_dir = tmp_path / 'run'
    metrics = run_experiment(run_dir, '--scenario', 'wall_3d_slide', '--method', method,
                             '--device', 'emulator', timeout=90.0)
    driver = metrics['driver']
    assert driver['joints'] == '3' and 'protocol v3, 3 axes' in driver['device']
    assert driver['command_delay'] == str(DELAY) and driver['watchdog_trips'] == '0'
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
    # Timed commands: the command of sample k acts over [k+D, k+D+1] (a host stall makes a
    # few miss their interval, which then gets zero).
    n = len(force) - DELAY
    on_time = np.all(np.abs(force[:n] - applied[DELAY:]) < 1e-2, axis=1)
    assert on_time.mean() > 0.9, on_time.mean()
    # The passivation predicts across that delay: the device's interaction is passive
    # (measured -3.7e-5 to -7.4e-5 J; held commands: -0.12 to -93 J).
    assert energy.min() >= -1e-4, energy.min()
    assert device[0] >= -1e-4, device[0]
    assert metrics['max_depth_m'] < 5e-3

    if method == 'edcc':
        doc = analyze_nd_bag(run_dir / 'bag', tmp_path / 'figures')
        assert doc['scenarios']['wall_3d_slide']['edcc_normal']['min_energy_j'] == \
            pytest.approx(metrics['min_energy_j'], abs=1e-12)
