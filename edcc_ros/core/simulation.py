"""The offline closed loop: device, virtual environment and passivation in one process.

One sample k of the loop, in the order the ROS graph also uses:

1. the device samples its encoder: position y[k] and backward-difference velocity v[k];
2. the environment computes f_c[k] from (y[k], v[k]);
3. the passivation observes E[k] with the force applied over [k-1, k], and returns f[k];
4. the device applies tau[k] = -f[k] (saturated) and advances one sample.

The device is the device loop every device runs (:class:`edcc_ros.core.device.loop.DeviceLoop`):
in lockstep, or with the scenario's ``command_delay`` D as timed commands, f[k] acting over
[k+D, k+D+1].

The ROS nodes run exactly these calls on exactly these floats, so a lockstep run through the
graph reproduces :func:`simulate` to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from edcc_ros.core.passivation import Guards, Passivator
from edcc_ros.core.scenarios import Scenario


@dataclass
class Trajectory:
    """Per-sample records of one run (arrays of length ``steps``), SI units.

    ``force`` is the controller force f[k] commanded (resisting, +q pushes back), and
    ``applied_force`` the force actually applied after saturation (= -effort applied).
    ``fine_position``/``fine_force`` sample the continuous motion within each sample for the
    stiffness profile (filled only when ``fine`` > 0 was requested).
    """

    scenario: str
    method: str
    variant: str
    dt: float
    surface: float
    unit: str
    time: np.ndarray
    position: np.ndarray
    true_position: np.ndarray
    velocity: np.ndarray
    fc: np.ndarray
    force: np.ndarray
    applied_force: np.ndarray
    passivation_force: np.ndarray
    energy: np.ndarray
    reference_energy: np.ndarray
    revisit: np.ndarray
    diverged: bool = False
    counters: dict[str, int] = field(default_factory=dict)
    memory_entries: int = 0
    fine_position: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fine_force: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def steps(self) -> int:
        return len(self.time)


def simulate(scenario: Scenario, method: str, variant: str = 'dissipative',
             guards: Guards | None = None, fine: int = 0) -> Trajectory:
    """Run ``scenario`` with ``method`` for ``scenario.steps`` samples.

    The run stops early, flagged ``diverged``, if the position leaves
    ``scenario.divergence_limit`` or the state stops being finite.

    :param fine: if > 0, also record the true position at ``fine`` points inside every sample.
    """
    if fine < 0:
        raise ValueError(f'fine must be >= 0, got {fine!r}')
    n = scenario.steps
    env = scenario.make_environment()
    device = scenario.make_device()
    plant = device.plant
    # The controller knows the device's transport delay and predicts across it.
    pas = Passivator(scenario.dt, method, variant,
                     guards if guards is not None else scenario.guards,
                     memory_resolution=scenario.resolution,
                     command_delay=scenario.command_delay)
    cols = {name: np.zeros(n) for name in (
        'time', 'position', 'true_position', 'velocity', 'fc', 'force', 'applied_force',
        'passivation_force', 'energy', 'reference_energy')}
    revisit = np.zeros(n, dtype=bool)
    fine_pos = np.zeros(n * fine)
    fine_force = np.zeros(n * fine)
    fractions = [j / fine for j in range(fine)]
    surface = env.surface
    limit = scenario.divergence_limit
    applied_prev = 0.0
    diverged = False
    steps = n
    for k in range(n):
        true_q = plant.position
        if not (math.isfinite(true_q) and abs(true_q) <= limit):
            diverged, steps = True, k
            break
        y, v = device.read()
        fc = env.force(y, v)
        f = pas.step(y, v, surface, fc, applied_prev)
        if fine:
            held = device.due(-f)
            for j, frac in enumerate(fractions):
                fine_pos[k * fine + j] = plant.between(held, frac)
            fine_force[k * fine:(k + 1) * fine] = -held
        applied_prev = -device.write(-f)
        cols['time'][k] = k * scenario.dt
        cols['position'][k] = y
        cols['true_position'][k] = true_q
        cols['velocity'][k] = v
        cols['fc'][k] = fc
        cols['force'][k] = f
        cols['applied_force'][k] = applied_prev
        cols['passivation_force'][k] = pas.passivation_force
        cols['energy'][k] = pas.energy
        cols['reference_energy'][k] = pas.reference_energy
        revisit[k] = pas.revisit
    trimmed = {name: col[:steps] for name, col in cols.items()}
    return Trajectory(
        scenario=scenario.name, method=method, variant=variant, dt=scenario.dt,
        surface=surface, unit=scenario.unit, revisit=revisit[:steps], diverged=diverged,
        counters={
            'velocity_guard': pas.velocity_guard_count,
            'force_guard': pas.force_guard_count,
            'passivation': pas.passivation_count,
            'saturation': device.saturation_count,
        },
        memory_entries=pas.memory.entries,
        fine_position=fine_pos[:steps * fine], fine_force=fine_force[:steps * fine],
        **trimmed)
