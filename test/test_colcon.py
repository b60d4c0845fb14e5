"""colcon from PyPI builds the package as a ROS install does, and its executables run."""

import json
import os
from pathlib import Path
import subprocess
import sys

ROOT = Path(__file__).resolve().parents[1]


def test_colcon_build_installs_runnable_executables(tmp_path):
    colcon = Path(sys.executable).parent / 'colcon'
    build = subprocess.run(
        [str(colcon), '--log-base', str(tmp_path / 'log'), 'build', '--paths', str(ROOT),
         '--build-base', str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    prefix = tmp_path / 'install' / 'edcc_ros'
    lib = prefix / 'lib' / 'edcc_ros'
    for exe in ('sim_device', 'virtual_environment', 'passivation', 'run_experiment',
                'reproduce_paper'):
        assert (lib / exe).is_file(), exe
    assert (prefix / 'share' / 'edcc_ros' / 'launch' / 'edcc.launch.py').is_file()
    assert (prefix / 'share' / 'edcc_ros' / 'config' / 'graph.yaml').is_file()
    # What `ros2 run edcc_ros <name>` would execute, with what `source install/setup.bash`
    # would set, and from a directory outside the source tree.
    env = dict(os.environ)
    site = prefix / 'lib' / f'python{sys.version_info.major}.{sys.version_info.minor}' / \
        'site-packages'
    env['PYTHONPATH'] = str(site)
    env['AMENT_PREFIX_PATH'] = str(prefix)
    bad = subprocess.run([str(lib / 'passivation'), '--ros-args', '-p', 'method:=pid'],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert bad.returncode == 2 and "unknown method 'pid'" in bad.stderr, bad.stderr
    assert 'Traceback' not in bad.stderr
    out = tmp_path / 'run'
    run = subprocess.run([str(lib / 'run_experiment'), '--scenario', 'wall_800', '--duration',
                          '0.3', '--composed', '--quiet', '--out', str(out)],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert str(site) in subprocess.run(
        [sys.executable, '-c', 'import edcc_ros; print(edcc_ros.__file__)'],
        capture_output=True, text=True, env=env, cwd=tmp_path).stdout
    doc = json.loads((out / 'metrics.json').read_text())
    assert doc['scenarios']['wall_800']['edcc']['steps'] == 300
