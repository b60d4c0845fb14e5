"""The N-DOF scenarios against issue #15's targets (docs/multidof.md, "Measured").

Targets: EDCC and TDPA keep every scenario passive (E >= -1e-4 J) and bounded where ``none``
is not; sliding along a stiff wall, EDCC's passivation does at most 10 % of TDPA's tangential
braking work, with a lower peak force. docs/multidof.md states what "where none diverges"
means as measured: a bounded limit cycle that generates energy without bound.
"""

from dataclasses import replace

import numpy as np
import pytest

from edcc_ros.analysis.multidof import nd_metrics
from edcc_ros.core.multidof_scenarios import (get_nd_scenario, held_out_scenarios,
                                              NDOF_SCENARIOS, simulate_nd)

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
def test_without_passivation_the_stiff_contact_generates_energy_for_as_long_as_it_lasts(
        metrics, name):
    """The divergence criterion of docs/multidof.md ("Does none diverge?"): the state stays
    bounded (a bouncing limit cycle), but the loop generates energy at a steady rate while
    pressed, so the energy it has generated grows without bound with the contact's
    duration."""
    m = metrics[name]['none']
    assert not m['diverged']
    assert m['generated_power_w'] > 0.5
    assert m['min_energy_j'] < -1.0
    assert m['contact_losses'] >= 10
    assert m['normal_oscillation_m'] > 0.02


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
@pytest.mark.parametrize('method', ['tdpa', 'edcc_normal'])
def test_tdpa_and_edcc_normal_keep_the_contact_bounded_and_generate_nothing(metrics, name,
                                                                            method):
    m = metrics[name][method]
    assert not m['diverged']
    assert m['max_depth_m'] < 3e-3
    assert m['normal_oscillation_m'] < 2.5e-3
    assert m['generated_power_w'] < 0.01
    assert m['generated_power_w'] < 0.01 * metrics[name]['none']['generated_power_w']


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
@pytest.mark.parametrize('method', ['tdpa', 'edcc_normal'])
def test_tdpa_and_edcc_normal_keep_every_scenario_passive(metrics, name, method):
    """Target of #15: E never below -1e-4 J. Before the model prediction EDCC missed it on
    the corner and the arm (-4.6e-4, -6.5e-4 J) and TDPA on all four (-9.2e-4 to
    -1.9e-3 J)."""
    m = metrics[name][method]
    assert m['min_energy_j'] >= -1e-4
    assert m['energy_below_tolerance_samples'] == 0
    assert m['final_energy_j'] > 0.0


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_edcc_normal_does_not_brake_the_slide(metrics, name):
    edcc, tdpa = metrics[name]['edcc_normal'], metrics[name]['tdpa']
    assert tdpa['tangential_braking_work_j'] > 0.01
    assert abs(edcc['tangential_braking_work_j']) <= 0.1 * tdpa['tangential_braking_work_j']
    # What the passivation does remove, it removes along the normal.
    assert edcc['normal_passivation_work_j'] > 0.0


@pytest.mark.parametrize('name', sorted(NDOF_SCENARIOS))
def test_edcc_normal_has_a_lower_peak_force_and_a_more_symmetric_profile_than_tdpa(
        metrics, name):
    m = metrics[name]
    assert m['edcc_normal']['peak_passivation_force_n'] < m['tdpa']['peak_passivation_force_n']
    assert m['edcc_normal']['symmetry_index'] < m['tdpa']['symmetry_index']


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


def test_held_out_scenarios_are_seeded_and_well_formed():
    a, b = held_out_scenarios(6, seed=4), held_out_scenarios(6, seed=4)
    assert [s.environment_params for s in a] == [s.environment_params for s in b]
    assert held_out_scenarios(6, seed=5)[0].environment_params != a[0].environment_params
    for sc in a:
        env = sc.make_environment()
        normals = ([env.normal] if sc.environment == 'plane' else list(env.normals))
        for n in normals:
            assert sum(c * c for c in n) == pytest.approx(1.0)
        if sc.environment == 'corner':
            assert abs(float(np.dot(*normals))) <= 0.5
        # The start is outside every face, and the press reaches 20 mm behind them.
        c = env.new_contact()
        env.geometry(sc.start, c)
        assert max(c.depth) < 0.0
        env.geometry(sc.make_hand().setpoint(sc.slide[0])[0], c)
        assert min(c.depth) == pytest.approx(0.02 * (1.0 + (float(np.dot(*normals))
                                                            if len(normals) == 2 else 0.0)))
    with pytest.raises(ValueError, match='held-out count'):
        held_out_scenarios(0)


@pytest.mark.parametrize('method', ['tdpa', 'edcc_normal'])
def test_held_out_scenarios_stay_passive(method):
    """Runs no constant was chosen on (seeded normals, 9-36 kN/m, 0.5-2 s slides)."""
    for sc in held_out_scenarios(6, seed=11):
        tr = simulate_nd(sc, method)
        assert not tr.diverged, sc.name
        assert tr.energy.min() >= -1e-4, sc.name


def test_without_the_hands_damper_none_diverges_and_the_passivated_slide_stays_bounded():
    """docs/multidof.md, "Does none diverge?": with the hand's damper removed the
    unpassivated oscillation grows to tenths of a metre; TDPA and EDCC-normal keep the
    Cartesian slide passive and its depth within millimetres."""
    sc = replace(get_nd_scenario('wall_3d_slide'), hand_damping=0.0)
    m = {method: nd_metrics(simulate_nd(sc, method))
         for method in ('none', 'tdpa', 'edcc_normal')}
    assert m['none']['normal_oscillation_m'] > 0.1
    assert m['none']['generated_power_w'] > 5.0
    for method in ('tdpa', 'edcc_normal'):
        assert m[method]['min_energy_j'] >= -1e-4
        assert m[method]['max_depth_m'] < 5e-3
