"""The N-DOF scenarios against issue #15's targets (docs/multidof.md, "Measured").

Targets: EDCC and TDPA keep every scenario passive (E >= -1e-4 J) and bounded where ``none``
is not; sliding along a stiff wall, EDCC's passivation does at most 10 % of TDPA's tangential
braking work, with a lower peak force. Where a target is missed this file asserts what
holds and docs/multidof.md states by how much it is missed.
"""

import numpy as np
import pytest

from edcc_ros.analysis.multidof import nd_metrics
from edcc_ros.core.multidof_scenarios import get_nd_scenario, NDOF_SCENARIOS, simulate_nd

METHODS = ('none', 'tdpa', 'edcc_axis', 'edcc_normal')


@pytest.fixture(scope='module')
def runs():
    return {name: {m: simulate_nd(sc, m) for m in METHODS}
            for name, sc in NDOF_SCENARIOS.items()}


@pytest.fixture(scope='module')
def metrics(runs):
    return {name: {m: nd_metrics(tr) for m, tr in by.items()} for name, by in runs.items()}


def test_the_scenarios_exist():
    assert set(NDOF_SCENARIOS) == {'wall_3d_slide', 'sphere_3d', 'corner_3d',
                                   'planar_arm_wall'}
    with pytest.raises(ValueError, match='unknown N-DOF scenario'):
        get_nd_scenario('wall_4d')


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_without_passivation_the_stiff_contact_is_active_and_bounces(metrics, name):
    m = metrics[name]['none']
    # The hand keeps pressing, yet the contact is lost again and again, and the loop
    # generates joules where a passive one would hold millijoules.
    assert m['min_energy_j'] < -1.0
    assert m['contact_losses'] >= 10
    assert m['normal_oscillation_m'] > 0.02


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
@pytest.mark.parametrize('method', ['tdpa', 'edcc_normal'])
def test_tdpa_and_edcc_normal_keep_the_contact_bounded(metrics, name, method):
    m = metrics[name][method]
    assert not m['diverged']
    assert m['max_depth_m'] < 3e-3
    assert m['normal_oscillation_m'] < 2.5e-3


@pytest.mark.parametrize('name', ['wall_3d_slide', 'sphere_3d'])
def test_edcc_normal_keeps_the_slides_on_a_plane_and_a_sphere_passive(metrics, name):
    m = metrics[name]['edcc_normal']
    assert m['min_energy_j'] >= -1e-4
    assert m['energy_below_tolerance_samples'] == 0


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_energy_stays_within_what_was_measured(metrics, name):
    """Target E >= -1e-4 J: met by EDCC-normal on the plane and the sphere; missed on the
    corner and the arm in isolated samples (at most 10 per run, minimum -6.5e-4 J), and by
    TDPA everywhere (minimum -1.9e-3 J, its one-sample dip at impact the largest); the
    unpassivated loop reaches -1.6 J to -11 J. Both end every run with E > 0."""
    edcc, tdpa = metrics[name]['edcc_normal'], metrics[name]['tdpa']
    assert edcc['min_energy_j'] > -7e-4
    assert edcc['energy_below_tolerance_samples'] <= 10
    assert tdpa['min_energy_j'] > -2e-3
    assert edcc['final_energy_j'] > 0.0
    assert tdpa['final_energy_j'] > 0.0


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_edcc_normal_does_not_brake_the_slide(metrics, name):
    edcc, tdpa = metrics[name]['edcc_normal'], metrics[name]['tdpa']
    assert tdpa['tangential_braking_work_j'] > 0.01
    assert abs(edcc['tangential_braking_work_j']) <= 0.1 * tdpa['tangential_braking_work_j']
    # What the passivation does remove, it removes along the normal.
    assert edcc['normal_passivation_work_j'] > 0.0


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_edcc_normal_has_a_lower_peak_force_than_tdpa(metrics, name):
    m = metrics[name]
    assert m['edcc_normal']['peak_passivation_force_n'] < m['tdpa']['peak_passivation_force_n']


@pytest.mark.parametrize('name', ['wall_3d_slide', 'sphere_3d', 'corner_3d'])
def test_per_axis_memories_brake_sliding_on_oblique_surfaces(metrics, name):
    """The rejected candidate: each axis sees its share of the normal force do work back and
    forth while the whole is conservative, and damps the tangential motion, harder than
    TDPA."""
    m = metrics[name]
    assert (m['edcc_axis']['tangential_braking_work_j']
            > 2.0 * m['tdpa']['tangential_braking_work_j'])


def test_corner_face_energies_sum_to_the_observer_energy(runs):
    tr = runs['corner_3d']['edcc_normal']
    assert np.abs(tr.face_energy).max(axis=0).min() > 1e-4    # both walls were pressed
    np.testing.assert_allclose(tr.face_energy.sum(axis=1), tr.energy, rtol=0, atol=1e-12)


def test_the_arm_is_rendered_through_its_jacobian(runs):
    tr = runs['planar_arm_wall']['edcc_normal']
    # The wall is y > 0.25 m in task space; the joints both move, the tool slides in x.
    assert np.ptp(tr.q, axis=0).min() > 0.1
    assert tr.x[:, 1].max() == pytest.approx(0.25, abs=3e-3)
    slide = slice(int(0.8 / tr.dt), int(1.8 / tr.dt))
    assert np.ptp(tr.x[slide, 0]) > 0.1
