"""launch/edcc.launch.py builds the same nodes as run_experiment, from config/graph.yaml.

`launch` and `launch_ros` are not on PyPI, so this test gives the launch file minimal
stand-ins for the four names it imports and checks what it asks them to start.
"""

import importlib.util
from pathlib import Path
import sys
import types

from edcc_ros.core.scenarios import get_scenario
from edcc_ros.graph import load_graph, scenario_parameters

ROOT = Path(__file__).resolve().parents[1]


def load_launch_file(monkeypatch, arguments):
    created = []

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return arguments[self.name]

    def node(**kwargs):
        created.append(kwargs)
        return kwargs

    fake = {
        'launch': types.SimpleNamespace(LaunchDescription=list),
        'launch.actions': types.SimpleNamespace(
            DeclareLaunchArgument=lambda name, default_value: (name, default_value),
            OpaqueFunction=lambda function: function),
        'launch.substitutions': types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        'launch_ros.actions': types.SimpleNamespace(Node=node),
    }
    for name, module in fake.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('edcc_launch', ROOT / 'launch' /
                                                  'edcc.launch.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod, created


def test_launch_file_starts_the_graph_of_graph_yaml_with_scenario_parameters(monkeypatch):
    args = {'scenario': 'pendulum', 'method': 'tdpa', 'variant': 'strict', 'mode': 'realtime',
            'duration': '3', 'params_file': str(ROOT / 'config' / 'edcc_ros.yaml')}
    mod, created = load_launch_file(monkeypatch, args)
    desc = mod.generate_launch_description()
    declared = {a[0] for a in desc if isinstance(a, tuple)}
    assert declared == set(args)
    desc[-1](context=None)  # the OpaqueFunction
    assert [n['executable'] for n in created] == [s.executable for s in load_graph()]
    expected = scenario_parameters(get_scenario('pendulum'), 'tdpa', 'strict', 'realtime', 3.0)
    for n in created:
        assert n['package'] == 'edcc_ros'
        assert n['parameters'] == [args['params_file'], expected[n['name']]]
