"""Timed commands that come too late: the passivation counted them in flight, the device
applied zero instead (one process per node on a loaded machine; docs/device-aware.md, "Late
commands"). The energy they moved is the windfall; the methods compare the energy as planned,
and keep the observed one from falling below zero."""

import pytest

from edcc_ros.analysis.stalls import simulate_stalls
from edcc_ros.core.passivation import Passivator
from edcc_ros.core.scenarios import get_scenario

pytestmark = pytest.mark.unit

DT = 1e-3


def test_the_windfall_is_the_work_of_what_acted_less_what_was_planned():
    pas = Passivator(DT, 'tdpa', command_delay=2, unanswered='zero')
    pas.observe(0.100, 0.0)
    assert pas.control(0.100, 1.0, 0.1, 5.0) == 5.0       # acts over [k+2, k+3]
    pas.observe(0.101, 0.0)
    pas.control(0.101, 1.0, 0.1, 6.0)
    pas.observe(0.102, 0.0)
    pas.control(0.102, 1.0, 0.1, 7.0)
    assert pas.windfall == 0.0              # zeros were planned for the first two intervals
    pas.observe(0.103, 5.0)                 # 5 N acted over [0.102, 0.103], as planned
    pas.control(0.103, 1.0, 0.1, 8.0)
    assert pas.windfall == 0.0
    pas.observe(0.104, 0.0)                 # 6 N was planned: its command came too late
    assert pas.windfall == pytest.approx(-6.0 * 0.001)
    assert pas.energy == pytest.approx(5.0 * 0.001)          # the observed energy is exact


def test_the_windfall_is_settled_once_the_delay_line_is_empty():
    pas = Passivator(DT, 'tdpa', command_delay=2, unanswered='zero')
    pas.observe(0.0, 0.0)
    pas.control(0.0, 0.0, 0.1, 1.0)         # in contact
    pas.windfall = 1e-3
    for k in range(1, 3):
        pas.observe(0.0, 0.0)
        pas.control(0.0, 0.0, 0.1, 0.0)
        assert pas.windfall == 1e-3         # not yet: zero forces for D + 1 samples
    pas.observe(0.0, 0.0)
    pas.control(0.0, 0.0, 0.1, 0.0)
    assert pas.windfall == 0.0


def test_without_passivation_a_late_command_adds_no_force():
    """The floor E_pred >= 0 is a passivating method's: 'none' passes f_c through whatever the
    windfall, where TDPA, told the same, adds f_d."""
    forces = {}
    for method in ('none', 'tdpa'):
        pas = Passivator(DT, method, command_delay=1, unanswered='zero')
        pas.observe(0.100, 0.0)
        pas.control(0.100, 1.0, 0.1, 5.0)          # 5 N for [1, 2]
        pas.observe(0.101, 0.0)
        pas.control(0.101, 1.0, 0.1, 5.0)
        pas.observe(0.102, 0.0)                    # it came too late: a shortfall of 5 mJ
        assert pas.windfall == pytest.approx(-5.0 * 0.001)
        forces[method] = (pas.control(0.102, 1.0, 0.1, -20.0), pas.passivation_force)
    assert forces['none'] == (-20.0, 0.0)
    assert forces['tdpa'][1] != 0.0


@pytest.mark.parametrize('method', ['edcc', 'tdpa'])
def test_late_commands_at_the_wall_leave_the_energy_at_zero_or_above(method):
    """wall_800, D = 2, 1 % of samples start 1-3 late answers, 12 s, seeds 0-9. Before the
    windfall was accounted, EDCC fell below -1e-4 J in 9 of 10 runs (worst -2.0 mJ; -0.34 J
    at seed 18, spending a windfall or catching up at once with large forces) and TDPA in 5
    (worst -2.6 mJ). Now EDCC stays within -1e-4 J in every run; TDPA in 9, its worst -1.08
    mJ, the acceleration prediction's error over one interval after a force step."""
    sc = get_scenario('wall_800')
    lows = [simulate_stalls(sc, method, seed=s, stall_probability=0.01, stall_length=(1, 3),
                            steps=12000, late=True).min_energy for s in range(10)]
    print(f'{method}: min E per seed [mJ]', [round(e * 1e3, 3) for e in lows])
    assert sum(e >= -1e-4 for e in lows) >= (10 if method == 'edcc' else 9), lows
    assert min(lows) >= -1.5e-3, lows
