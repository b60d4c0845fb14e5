"""config/hardware.yaml, the parameter overrides for a real device, against the graph."""

import pytest


def test_hardware_overrides_match_what_the_graph_uses():
    """config/hardware.yaml (for ros2 run on a real device) and use_hardware (for
    run_experiment) must set the same delay, policy, prediction and limit, and name only
    parameters that exist."""
    from pathlib import Path

    from edcc_ros.core.scenarios import get_scenario
    from edcc_ros.graph import default_parameters, scenario_parameters, use_hardware
    config = Path(__file__).resolve().parents[1] / 'config'
    base = default_parameters(config / 'edcc_ros.yaml')
    hw = default_parameters(config / 'hardware.yaml')
    for node, values in hw.items():
        assert set(values) <= set(base[node]), (node, set(values) - set(base[node]))
    params = scenario_parameters(get_scenario('pendulum'), 'edcc', mode='realtime')
    use_hardware(params, get_scenario('pendulum'), '/dev/null', auto_enable=False)
    for node in ('passivation', 'device_driver'):
        for name, value in hw[node].items():
            assert params[node][name] == pytest.approx(value) if isinstance(value, float) \
                else params[node][name] == value, (node, name)
    assert hw['passivation']['command_delay'] == hw['device_driver']['command_delay'] >= 1
