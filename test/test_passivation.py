"""EDCC and TDPA (eqs. 6-11, 13) and the guards."""

import math
import random

import pytest

from edcc_ros.core.passivation import Guards, Passivator
from edcc_ros.core.scenarios import get_scenario

pytestmark = pytest.mark.unit

DT = 1e-3


def constant_velocity_run(method, variant, seed=1):
    """Out and back at constant speed with an *active* random controller force.

    The velocity handed to the controller is the one of the coming interval, so eq. 8's
    constant-velocity assumption holds exactly and eq. 11 must hold to rounding.
    """
    rng = random.Random(seed)
    n = 200
    xs = [0.1 + 1e-4 * k for k in range(n)] + [0.1 + 1e-4 * (n - 2 - k) for k in range(n - 1)]
    pas = Passivator(DT, method, variant, Guards(velocity_threshold=0.0))
    applied = 0.0
    rows = []
    for k in range(len(xs) - 1):
        v = (xs[k + 1] - xs[k]) / DT
        # Pressing: f_c ~ 3 N; releasing: up to 6 N, i.e. more energy out than in (active).
        fc = rng.uniform(2.0, 4.0) if v > 0 else rng.uniform(3.0, 6.0)
        f = pas.step(xs[k], v, 0.1, fc, applied)
        rows.append((k, pas.energy, pas.memory.lookup(0.1 - xs[k]), pas.passivation_force))
        applied = f
    return rows


def test_under_constant_velocity_edcc_lands_exactly_on_the_memory_energy():
    rows = constant_velocity_run('edcc', 'dissipative')
    engaged = [k for k, *_, fd in rows[:-1] if fd != 0.0]
    assert len(engaged) > 50  # the active release really needs passivation
    for k in engaged:
        # eq. 11: the energy one sample after engagement equals E_mem at the new error.
        _, e_next, mem_next, _ = rows[k + 1]
        assert e_next == pytest.approx(mem_next, abs=1e-12)


def test_dissipative_condition_holds_on_every_revisit():
    for k, energy, mem, _ in constant_velocity_run('edcc', 'dissipative'):
        if not math.isnan(mem):
            assert energy >= mem - 1e-12, k


def test_strict_variant_keeps_energy_equal_to_memory():
    rows = constant_velocity_run('edcc', 'strict')
    revisits = [(k, e, m) for k, e, m, _ in rows if not math.isnan(m)]
    assert len(revisits) > 150
    for k, energy, mem in revisits[1:]:
        assert energy == pytest.approx(mem, abs=1e-12), k


def test_passive_variant_keeps_energy_non_negative_and_above_memory():
    # Start with an active push *into* the wall: only the passive variant checks E >= 0 there.
    pas = Passivator(DT, 'edcc', 'passive', Guards(velocity_threshold=0.0))
    applied = 0.0
    for k in range(100):
        x, v = 0.1 + 1e-4 * k, 0.1
        f = pas.step(x, v, 0.1, -2.0, applied)  # f_c pulls into the wall: active
        assert pas.energy >= -1e-12, k
        mem = pas.memory.lookup(0.1 - x)
        if not math.isnan(mem):
            assert pas.energy >= mem - 1e-12
        applied = f
    dis = Passivator(DT, 'edcc', 'dissipative', Guards(velocity_threshold=0.0))
    applied = 0.0
    for k in range(100):
        applied = dis.step(0.1 + 1e-4 * k, 0.1, 0.1, -2.0, applied)
    assert dis.energy < -1e-3  # the dissipative variant lets new ground be active


def test_edcc_with_an_all_zero_reference_is_tdpa():
    sc = get_scenario('wall_18k')
    outputs = {}
    for method in ('tdpa', 'edcc'):
        env, dev = sc.make_environment(), sc.make_device()
        pas = Passivator(sc.dt, method, guards=sc.guards)
        # A memory holding E = 0 over the whole workspace: every error is a revisit of 0.
        pas.memory.record(-10.0, 0.0)
        pas.memory.record(10.0, 0.0)
        applied, forces = 0.0, []
        for _ in range(sc.steps):
            y, v = dev.read()
            applied = -dev.write(-pas.step(y, v, env.surface, env.force(y, v), applied))
            forces.append((applied, pas.energy, pas.passivation_force))
        outputs[method] = forces
    assert any(fd != 0.0 for *_, fd in outputs['tdpa'])
    assert outputs['edcc'] == outputs['tdpa']


def test_velocity_guard_suppresses_damping_below_threshold():
    pas = Passivator(DT, 'tdpa', guards=Guards(velocity_threshold=1e-3, max_force=10.0))
    pas.step(0.1, 0.0, 0.1, 0.0, 0.0)
    f = pas.step(0.1 + 1e-9, -1e-6, 0.1, 5.0, -100.0)  # energy negative, |v| below threshold
    assert pas.energy < 0
    assert f == 5.0 and pas.passivation_force == 0.0
    assert pas.velocity_guard_count == 1


def test_force_guard_caps_the_division_by_a_tiny_velocity():
    pas = Passivator(DT, 'tdpa', guards=Guards(velocity_threshold=1e-9, max_force=10.0))
    pas.step(0.1, 0.0, 0.1, 0.0, 0.0)
    f = pas.step(0.1 - 1e-6, -1e-6, 0.1, 5.0, 100.0)  # E = -1e-4 J, v = -1e-6 m/s
    # Unguarded, eq. 10 would ask for 1e-4 / 1e-9 = 1e5 N.
    assert math.isfinite(f)
    assert abs(pas.passivation_force) == 10.0
    assert pas.force_guard_count == 1


def test_a_method_switch_never_steps_the_passivation_force_by_more_than_the_cap():
    rng = random.Random(11)
    cap = 2.0
    pas = Passivator(DT, 'edcc', guards=Guards(velocity_threshold=0.0, max_force=cap))
    modes = [('none', 'dissipative'), ('tdpa', 'dissipative'), ('edcc', 'dissipative'),
             ('edcc', 'strict'), ('edcc', 'passive')]
    x, applied, fd_prev = 0.1, 0.0, 0.0
    for k in range(5000):
        switched = False
        if k % 7 == 0:
            mode = rng.choice(modes)
            switched = mode != (pas.method, pas.variant)
            pas.set_method(*mode)
        v = rng.uniform(-0.5, 0.5)
        x += v * DT
        applied = pas.step(x, v, 0.1, rng.uniform(-5.0, 5.0), applied)
        if switched:
            assert abs(pas.passivation_force - fd_prev) <= cap + 1e-12, k
        fd_prev = pas.passivation_force
    assert pas.switch_limit_count > 0  # the limit really had work to do


@pytest.mark.parametrize('kwargs, match', [
    ({'dt': 0.0}, 'dt'), ({'dt': -1e-3}, 'dt'), ({'dt': math.inf}, 'dt'),
    ({'method': 'pid'}, 'method'), ({'variant': 'lenient'}, 'variant'),
])
def test_bad_configuration_is_rejected_by_name(kwargs, match):
    args = {'dt': DT, 'method': 'edcc', 'variant': 'dissipative'} | kwargs
    with pytest.raises(ValueError, match=match):
        Passivator(args['dt'], args['method'], args['variant'])


@pytest.mark.parametrize('guards, match', [
    ({'velocity_threshold': -1.0}, 'velocity_threshold'),
    ({'max_force': 0.0}, 'max_force'), ({'max_force': math.nan}, 'max_force'),
])
def test_bad_guards_are_rejected(guards, match):
    with pytest.raises(ValueError, match=match):
        Guards(**guards)


@pytest.mark.parametrize('args', [
    (math.nan, 0.0, 0.1, 0.0, 0.0), (0.1, math.inf, 0.1, 0.0, 0.0),
    (0.1, 0.0, 0.1, math.nan, 0.0), (0.1, 0.0, 0.1, 0.0, -math.inf),
])
def test_non_finite_input_raises_instead_of_returning_nan(args):
    with pytest.raises(ValueError, match='finite'):
        Passivator(DT).step(*args)


def test_a_delay_aware_prediction_restores_passivity_across_a_transport_delay():
    # One sample of transport delay (any real-time loop has one) makes the paper's one-step
    # prediction late; predicting across the delay keeps every wall exit passive.
    from edcc_ros.analysis.metrics import first_contact_span
    from edcc_ros.core.simulation import simulate
    sc = get_scenario('pendulum').with_(command_delay=1)
    worst = {}
    for compensate in (False, True):
        env, dev = sc.make_environment(), sc.make_device()
        pas = Passivator(sc.dt, 'edcc', guards=sc.guards, memory_resolution=sc.resolution,
                         command_delay=1 if compensate else 0)
        applied, energy, pen = 0.0, [], []
        for _ in range(sc.steps):
            y, v = dev.read()
            applied = -dev.write(-pas.step(y, v, env.surface, env.force(y, v), applied))
            energy.append(pas.energy)
            pen.append(y - env.surface)
        exits = [k for k in range(1, len(pen)) if pen[k] <= 0 < pen[k - 1]]
        assert len(exits) >= 3
        worst[compensate] = min(energy[k] for k in exits)
    assert worst[False] < -1e-3  # 10 % of the 0.023 J the fall brings in
    assert worst[True] > -1e-6
    # simulate() gives the controller the scenario's delay.
    tr = simulate(sc, 'edcc')
    c, ex = first_contact_span(tr.position - tr.surface)
    assert tr.energy[ex] > -1e-6


@pytest.mark.parametrize('unanswered, in_flight', [('zero', 1.0 + 0.0), ('hold', 1.0 + 1.0)])
def test_an_unanswered_sample_keeps_its_slot_in_the_delay_line(unanswered, in_flight):
    """With a delay of 2, sample 1 observed but not answered still acts, over [3, 4]: with
    zero force on a device with timed commands, with the force before it on one that holds."""
    dt, v = 1e-3, 0.5
    p = Passivator(dt, 'none', command_delay=2, unanswered=unanswered)
    p.step(0.0, v, 1.0, 1.0, 0.0)                 # f[0] = 1 acts over [2, 3]
    p.observe(v * dt, 0.0)                        # sample 1: no time to answer it
    p.observe(2 * v * dt, 0.0)
    p.control(2 * v * dt, v, 1.0, 3.0)
    assert p.predicted_energy == pytest.approx(p.energy + (in_flight + 3.0) * v * dt)
    with pytest.raises(ValueError, match='unanswered'):
        Passivator(dt, unanswered='drop')


def test_with_an_effort_limit_the_prediction_uses_the_force_the_actuator_can_apply():
    """A saturated force in flight must count as what the actuator applies: counted at its
    commanded 5 N·m it would promise 2.5 times the absorption the 2 N·m limit delivers."""
    dt, v = 1e-3, 0.5
    p = Passivator(dt, 'none', command_delay=1, max_effort=2.0)
    assert p.step(0.0, v, 1.0, 5.0, 0.0) == 2.0          # f_c beyond the limit: clipped
    p.step(v * dt, v, 1.0, 1.0, 0.0)         # D = 1: nothing acted over the first interval
    assert p.predicted_energy == pytest.approx(p.energy + (2.0 + 1.0) * v * dt)
    unlimited = Passivator(dt, 'none', command_delay=1)
    assert unlimited.step(0.0, v, 1.0, 5.0, 0.0) == 5.0   # the paper's controller: no limit
    with pytest.raises(ValueError, match='max_effort'):
        Passivator(dt, max_effort=0.0)


def test_acceleration_prediction_is_exact_for_constant_acceleration():
    """Across a delay of one sample: the force in flight over [k, k+1] and f_c over
    [k+1, k+2], on the displacements a constant acceleration really gives."""
    dt, a = 1e-3, 800.0

    def x(k):
        return 0.5 * a * (k * dt) ** 2
    p = Passivator(dt, 'none', command_delay=1, prediction='acceleration')
    for k in range(4):
        # f = 2 goes in flight, and acts one sample later (none acted over [0, 1]).
        p.step(x(k), (x(k) - x(k - 1)) / dt, 1.0, 2.0, 2.0 if k > 1 else 0.0)
    k = 4
    p.observe(x(k), 2.0)
    p.control(x(k), (x(k) - x(k - 1)) / dt, 1.0, 1.0)
    exact = p.energy + 2.0 * (x(k + 1) - x(k)) + 1.0 * (x(k + 2) - x(k + 1))
    assert p.predicted_energy == pytest.approx(exact, rel=1e-9)
    q = Passivator(dt, 'none', command_delay=1)             # eq. 8: constant velocity
    for k in range(5):
        q.step(x(k), (x(k) - x(k - 1)) / dt, 1.0, 2.0 if k < 4 else 1.0, 2.0 if k > 1 else 0.0)
    assert q.predicted_energy != pytest.approx(exact, rel=1e-3)
