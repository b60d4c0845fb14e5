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

:func:`closed_loop` is that loop, the only one in the package: :func:`simulate` runs it on a
scenario, and the studies (:mod:`edcc_ros.analysis.stability`, :mod:`edcc_ros.analysis.stalls`)
run it on their own device with two hooks: ``answers`` (a host that leaves samples
unanswered) and ``after_step`` (a per-sample criterion that may end the run). Without hooks a
sample pays two ``is None`` tests for them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Callable

import numpy as np

from edcc_ros.core.device.loop import DeviceLoop
from edcc_ros.core.environments import Environment
from edcc_ros.core.passivation import Guards, Passivator
from edcc_ros.core.scenarios import Scenario
from edcc_ros.core.validation import ParameterError

#: ``answers(k)``: whether the host answers sample k (False: the device gets no command).
Answers = Callable[[int], bool]
#: ``after_step(k, y, f)``: sample k's interval is over (y the encoder position, f the force
#: commanded, NaN if unanswered); True ends the run after sample k.
AfterStep = Callable[[int, float, float], bool]

_COLUMNS = ('time', 'position', 'true_position', 'true_velocity', 'velocity', 'fc', 'force',
            'applied_force', 'passivation_force', 'energy', 'reference_energy')


@dataclass
class Trajectory:
    """Per-sample records of one run (arrays of length ``steps``), SI units.

    ``force`` is the controller force f[k] commanded (resisting, +q pushes back; NaN, as
    ``fc``, for a sample the host did not answer), and ``applied_force`` the force actually
    applied over [k, k+1] after saturation (= -effort applied). ``true_position`` and
    ``true_velocity`` are the plant's state at sample k, before the encoder.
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
    true_velocity: np.ndarray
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
    # The controller knows the device's transport delay and predicts across it.
    pas = Passivator(scenario.dt, method, variant,
                     guards if guards is not None else scenario.guards,
                     memory_resolution=scenario.resolution,
                     command_delay=scenario.command_delay)
    return closed_loop(scenario.make_device(), scenario.make_environment(), pas, scenario.steps,
                       divergence_limit=scenario.divergence_limit, fine=fine,
                       scenario=scenario.name, unit=scenario.unit)


def closed_loop(device: DeviceLoop, environment: Environment, passivator: Passivator,
                steps: int, *, divergence_limit: float = math.inf, fine: int = 0,
                answers: Answers | None = None, delivered: Answers | None = None,
                after_step: AfterStep | None = None,
                scenario: str = '', unit: str = 'm') -> Trajectory:
    """The closed loop (module docstring) for ``steps`` samples, recorded per sample.

    Before each sample the run stops, flagged ``diverged``, if the plant's position is not
    finite or ``|position| > divergence_limit``.

    :param fine: if > 0, also record the true position at ``fine`` points inside every sample.
    :param answers: if given, the host answers sample k only where ``answers(k)``: the
        passivation still observes it (eq. 1), and the device gets no command for it.
    :param delivered: if given, an answer to sample k reaches the device only where
        ``delivered(k)``: elsewhere it came too late, and the passivation, which sent it,
        counts it as in flight.
    :param after_step: if given, called after every sample; True ends the run there.
    :param scenario: the name the trajectory carries; ``unit`` its position unit.
    """
    if fine < 0:
        raise ParameterError(f'fine must be >= 0, got {fine!r}')
    n = steps
    env, pas, plant = environment, passivator, device.plant
    dt = device.dt
    # One list per column (a list item is cheaper to set than an array's), arrays at the end.
    cols: list[list[float]] = [[0.0] * n for _ in _COLUMNS]
    (times, positions, true_positions, true_velocities, velocities, fcs, forces, applied,
     passivation_forces, energies, references) = cols
    revisit = [False] * n
    fine_pos = np.zeros(n * fine)
    fine_force = np.zeros(n * fine)
    fractions = [j / fine for j in range(fine)]
    surface = env.surface
    limit = divergence_limit
    applied_prev = 0.0
    diverged = False
    fc = f = math.nan
    for k in range(n):
        true_q = plant.position
        if not (math.isfinite(true_q) and abs(true_q) <= limit):
            diverged, n = True, k
            break
        true_v = plant.velocity
        y, v = device.read()
        pas.observe(y, applied_prev)
        answered = answers is None or answers(k)
        if answered:
            fc = env.force(y, v)
            f = pas.control(y, v, surface, fc)
            if fine:
                held = device.due(-f)
                for j, frac in enumerate(fractions):
                    fine_pos[k * fine + j] = plant.between(held, frac)
                fine_force[k * fine:(k + 1) * fine] = -held
        else:
            fc = f = math.nan
        device.tick()
        if answered and (delivered is None or delivered(k)):
            device.answer(-f)
        applied_prev = -device.step()
        times[k] = k * dt
        positions[k] = y
        true_positions[k] = true_q
        true_velocities[k] = true_v
        velocities[k] = v
        fcs[k] = fc
        forces[k] = f
        applied[k] = applied_prev
        passivation_forces[k] = pas.passivation_force
        energies[k] = pas.energy
        references[k] = pas.reference_energy
        revisit[k] = pas.revisit
        if after_step is not None and after_step(k, y, f):
            n = k + 1
            break
    trimmed = {name: np.array(col[:n], dtype=float) for name, col in zip(_COLUMNS, cols)}
    return Trajectory(
        scenario=scenario, method=pas.method, variant=pas.variant, dt=dt,
        surface=surface, unit=unit, revisit=np.array(revisit[:n], dtype=bool), diverged=diverged,
        counters={
            'velocity_guard': pas.velocity_guard_count,
            'force_guard': pas.force_guard_count,
            'passivation': pas.passivation_count,
            'saturation': device.saturation_count,
        },
        memory_entries=pas.memory.entries,
        fine_position=fine_pos[:n * fine], fine_force=fine_force[:n * fine],
        **trimmed)
