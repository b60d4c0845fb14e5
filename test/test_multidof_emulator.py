"""The 3-DOF emulated device through run_experiment, the bag and analyze_bag (issue #15)."""

from __future__ import annotations

import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

from graph_helpers import ROOT, run_experiment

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
    # ... and the device's own record of it, from its encoder and amplifier: no sample of the
    # interaction is missing from the bag's energy.
    device = np.load(run_dir / 'device.npz')['energy']
    assert energy.min() == pytest.approx(device.min(), abs=1e-9)
    assert energy[-1] == pytest.approx(device[-1], abs=1e-9)
    # With held commands the device applies the command of sample k from its next tick on,
    # so over [k, k+1] it mostly applies the command of k-1 (docs/multidof-graph.md, "On the
    # emulator"). What the passivation guarantees is the interaction it decides on: each
    # command over its own interval keeps E passive...
    intended = np.concatenate([[0.0], np.cumsum(np.sum(force[:-1] * dq, axis=1))])
    assert intended.min() > -1e-4, intended.min()
    # ... and the sample of delay costs at most 2 J, where 'none' on the same device reaches
    # -86 J (measured -0.12 and -0.50 J with edcc).
    assert metrics['min_energy_j'] > -2.0, metrics['min_energy_j']
    # The lever stays in the device's workspace and out of the wall (none: 37 mm deep).
    assert np.max(np.abs(q)) < 0.25 and metrics['max_depth_m'] < 0.015
    assert not metrics['diverged']

    out = tmp_path / 'figures'
    proc = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'analyze_bag'),
                           str(run_dir / 'bag'), '--out', str(out)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'joints x, y, z' in proc.stdout
    for fig in ('path', 'energy', 'passivation'):
        assert (out / f'wall_3d_slide_{fig}.png').stat().st_size > 10_000
    doc = json.loads((out / 'metrics.json').read_text())
    assert doc['scenarios']['wall_3d_slide']['edcc_normal']['min_energy_j'] == pytest.approx(
        metrics['min_energy_j'], abs=1e-12)
