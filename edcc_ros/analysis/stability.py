"""The stability range, measured: a Z-width criterion and transparency figures per grid point.

This module defines one *protocol* (device, hand, effects, approach conditions), runs the
closed loop of one grid point ``(K, B, method)`` under it, and decides whether the point is
stable with a criterion that a bounce cannot fool. It is pure (no rclpy, no matplotlib) and
is driven by ``edcc_ros.tools.stability_sweep``.

Protocol (defaults of :class:`Protocol`; every effect switchable in :class:`Effects`)
--------------------------------------------------------------------------------------
* **Device.** The paper's Section III linear device, 0.1 kg, with a physical viscous damping
  of 0.2 N·s/m (an assumed value for a capstan-driven desktop device; switchable).
* **Units.** The sweep runs in linear units (m, N, N/m, N·s/m), like Section III. The
  Section IV encoder (1024 pulses/rev, x4 decoding, 10:1 transmission) resolves
  2 pi / 40960 rad = 1.53e-4 rad at the joint; behind a lever (capstan) of 0.1 m that is
  15.3 µm at the end-effector. That is the quantization step used here.
* **Actuator saturation.** 10 N (the order of a desktop device's peak force).
* **Velocity filter.** Backward difference followed by a first-order low-pass at 100 Hz, as
  a device driver publishes it; it feeds both the wall's damping term and the passivation.
* **Transport delay.** One sample between the force command and its application.
* **Control.** 1 kHz, zero-order hold, exact plant integration (``LinearPlant``).
* **Hand.** A mass-spring-damper coupled to the device: the hand's mass (0.1 kg) moves with
  the device, and a spring (500 N/m) and damper (2 N·s/m) connect it to a fixed set-point
  ``r`` 3 mm beyond the surface, i.e. the user presses with 1.5 N. These are the values of the
  Section IV-B scenario of this package and lie within the ranges reported for a hand
  holding a stylus or knob: fingertip damping of a few N·s/m and stiffness of a few hundred
  N/m rising with grip force (Hajian & Howe 1997, "Identification of the mechanical
  impedance at the human finger tip", J. Biomech. Eng. 119(1)), and wrist/hand models of a
  stylus grasp with effective masses of the order of 0.1 kg (Kuchenbecker, Park & Niemeyer
  2003, "Characterizing the human wrist for improved haptic interaction", IMECE); the ranges
  are quoted from memory, not from those papers' tables (docs/stability.md). With the hand
  switched off the human is the paper's constant 1 N force.
* **Approach.** Each grid point runs one case per approach velocity: the device starts
  1 mm in front of the surface moving at 0.05 m/s or 0.2 m/s (a slow and a brisk tap), and,
  for resting contact (velocity 0), at rest exactly at the surface, where the hand's preload
  then presses it into the wall. Each case lasts 2 s.
* **Guards.** No passivation force below 1e-3 m/s; ``|f_d|`` capped at
  ``max_passivation_force``, by default the actuator's 10 N. The cap is the controller's
  guard, so it stays when the saturation effect is switched off.

Stability criterion (per case; a grid point is stable if all its cases are)
---------------------------------------------------------------------------
Let ``M`` be the moving mass (device + hand), ``q, v`` the *true* position and velocity at
sample k, ``r`` the hand set-point, ``k_h`` the hand spring and ``F_h`` the constant human
force. The energy of device plus hand is ``S_k = M v_k^2 / 2 + k_h (q_k - r)^2 / 2`` and the
human has supplied ``W_k = F_h (q_k - q_0)`` (the set-point is fixed, so the hand spring's
work is already in ``S``). Energy balance gives exactly ``S_0 + W_k - S_k = E_c,k + D_k``:
what the wall took (``E_c = sum f_applied (q_{j+1} - q_j)``, exact under the zero-order hold,
with true positions, not the encoder's) plus what the physical dampers dissipated. Both are
computed from the plant's state at the samples, so no quadrature error enters.

1. **Energy (no net energy out of the wall).** At every sample where the device is out of
   the wall (true penetration <= 0, where the wall holds no energy) and at the last sample,
   ``S_k <= S_0 + W_k + tol_k``, i.e. ``E_c,k + D_k >= -tol_k``, with
   ``tol_k = 0.02 * max_{j<=k} |E_c,j| + K delta^2 / 2 + 1 µJ`` (2 % of the energy exchanged
   so far, plus one encoder count ``delta`` of wall energy, which no position-based
   measurement resolves). A violation must last more than 3 samples (or be at the end), so
   TDPA's one-sample lag (the paper's "negative for one sample") is not counted, but a
   bounce that leaves with more energy than it brought is, however the rebound looks: out
   of the wall nothing can give the energy back. This is the passivity notion of Colgate &
   Schenkel (1997, "Passivity of a class of sampled-data systems: application to haptic
   interfaces", J. Robotic Systems 14(1)); for a sampled spring-damper without further
   effects they show it holds iff ``b > K T / 2 + |B|``.
2. **Decay in contact.** The peak-to-peak true position over the last 20 % of the run must be
   at most 0.1 of that over the first 20 % after the first contact, or below a floor of two
   encoder counts plus 1 µm (a +-1 count limit cycle is what a quantized position allows).
   The hand and device dampers alone decay a contact oscillation by ``exp(-b/(2M) * 1.6 s)``
   = 1.5e-4 over that span, so 0.1 leaves a wide margin for a stable rendering, while a
   limit cycle (chatter) or a growing oscillation fails, even one the energy test accepts
   because the wall releases only what the dampers take out.
3. **No divergence.** The state stays finite and within 0.05 m of the surface.

A case stops at its first violation; transparency figures are meaningful for stable cases.

Press and slide (``slide_amplitude > 0``): the hand's set-point slides sinusoidally while the
hand presses, from resting contact. Its work ``W_k`` is then the damper term ``b_h r' dq`` per
sample plus the jump ``k_h ((q - r_{k+1})^2 - (q - r_k)^2) / 2`` of the spring's energy when
the set-point moves on, exact at the samples. The energy test applies at every sample. The
decay test becomes a chatter test: the late peak-to-peak of the position minus its 20-sample
moving average must stay below the amplitude floor.

Methods: the device-aware ones are told what ``Protocol.knowledge`` lists (delay, saturation
and the rules of docs/device-aware.md); ``tdpa_blind`` and ``edcc_blind`` are the paper's
controller, told only the memory resolution (:func:`make_passivator`).

Transparency figures (per case; a grid point reports the worst case)
--------------------------------------------------------------------
* ``rms_force_error_n``: RMS over the contact samples (true penetration > 0 or a non-zero
  force) of the displayed force (after passivation, delay and saturation, as applied) minus
  the ideal continuous wall ``K p + B dp/dt`` at the true state; ``rms_force_error_rel``
  divides it by the RMS ideal force there.
* ``peak_passivation_force_n``: ``max |f_d|``.
* ``symmetry_index``: :func:`edcc_ros.analysis.metrics.symmetry` of the first contact of an
  approach case (true penetration, applied force): RMS of release minus press force at the
  same penetration over the RMS press force; 0 is perfectly symmetric.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
import math
from typing import Any

import numpy as np

from edcc_ros.analysis.metrics import first_contact_span, symmetry
from edcc_ros.core.environments import make_environment
from edcc_ros.core.passivation import (CANDIDATE_RULES, DEFAULT_VARIANT, DEVICE_RULES, Guards,
                                       Passivator, REGISTRY)
from edcc_ros.core.plants import encoder_resolution, LinearPlant, SimulatedDevice
from edcc_ros.core.simulation import closed_loop
from edcc_ros.core.validation import (finite, non_negative, ParameterError, positive,
                                      positive_or_inf)


def method_variants() -> dict[str, tuple[str, str]]:
    """Method labels of a sweep -> (Passivator method, variant), from the method registry.

    Every registered method is told what :attr:`Protocol.knowledge` lists about the device
    (docs/device-aware.md), labelled by its name (``name_variant`` for a variant other than
    the default). Every method that ``passivates``, in its default variant, also runs as
    ``name_blind``: the device-blind controller, the paper's, told only the memory resolution.
    """
    labels = {(name if variant == DEFAULT_VARIANT else f'{name}_{variant}'): (name, variant)
              for name, variant in REGISTRY}
    labels.update({f'{name}_blind': (name, variant) for (name, variant), cls in REGISTRY.items()
                   if variant == DEFAULT_VARIANT and cls.passivates})
    return labels


#: :func:`method_variants` of the methods registered when this module was imported.
METHOD_VARIANTS: dict[str, tuple[str, str]] = method_variants()

#: What a device-aware controller can be told: the transport delay and the saturation (the
#: prediction spans them) and the device rules of :data:`DEVICE_RULES`.
KNOWLEDGE = ('delay', 'saturation') + DEVICE_RULES
#: What a protocol may also name: the rejected candidates (docs/stability.md), off by
#: default; the sweep's ``candidate_*`` studies switch each on beside the full knowledge.
#: ``acceleration_prediction`` predicts the horizon at constant acceleration (the second
#: difference of the encoder positions) instead of eq. 8's constant velocity.
CANDIDATES = CANDIDATE_RULES + ('acceleration_prediction',)

#: Names of the switchable device effects, in :class:`Effects` order.
EFFECTS = ('quantization', 'saturation', 'velocity_filter', 'delay', 'device_damping')

#: The Section IV encoder (1024 ppr, x4, 10:1) at the joint [rad].
JOINT_RESOLUTION = encoder_resolution(1024, 4, 10.0)


@dataclass(frozen=True)
class Effects:
    """Which realistic device effects are on (all by default)."""

    quantization: bool = True
    saturation: bool = True
    velocity_filter: bool = True
    delay: bool = True
    device_damping: bool = True
    hand: bool = True

    @classmethod
    def none(cls, hand: bool = True) -> 'Effects':
        """Every device effect off (the idealised simulation), with or without the hand."""
        return cls(False, False, False, False, False, hand)

    def label(self) -> str:
        """Short description, e.g. ``'quantization+delay, hand'``."""
        on = [name for name in EFFECTS if getattr(self, name)]
        return ('+'.join(on) if on else 'no effects') + (', hand' if self.hand else ', 1 N')


@dataclass(frozen=True)
class Protocol:
    """Device, hand, effects and approach conditions of a sweep (module docstring)."""

    dt: float = 1e-3                   # control period T [s]
    surface: float = 0.1               # wall surface [m]
    device_mass: float = 0.1           # [kg] (paper, Sec. III)
    device_damping: float = 0.2        # physical viscous damping b [N·s/m]
    lever_length: float = 0.1          # converts the joint encoder to the end-effector [m]
    max_force: float = 10.0            # actuator saturation [N]
    velocity_cutoff_hz: float = 100.0  # driver's velocity low-pass [Hz]
    delay_samples: int = 1             # transport delay [samples]
    hand_mass: float = 0.1             # [kg]
    hand_stiffness: float = 500.0      # [N/m]
    hand_damping: float = 2.0          # [N·s/m]
    hand_preload: float = 1.5          # force the hand spring presses with at the surface [N]
    human_force: float = 1.0           # constant force when the hand is off [N] (paper)
    approach_velocities: tuple[float, ...] = (0.0, 0.05, 0.2)  # [m/s]; 0 = resting contact
    approach_gap: float = 1e-3         # start distance in front of the surface [m]
    duration: float = 2.0              # per case [s]
    velocity_threshold: float = 1e-3   # passivation guard [m/s]
    max_passivation_force: float = math.inf  # passivation guard [N]; capped at max_force
    energy_tolerance: float = 0.02     # relative part of tol_k
    energy_floor: float = 1e-6         # absolute part of tol_k [J]
    energy_grace_samples: int = 3      # a violation must last longer than this [samples]
    decay_ratio: float = 0.1           # late / early amplitude must be below this
    window: float = 0.2                # early and late windows, fraction of the run
    amplitude_floor_counts: float = 2.0
    amplitude_floor: float = 1e-6      # [m]
    divergence_limit: float = 0.05     # |q - surface| beyond this is divergence [m]
    effects: Effects = field(default_factory=Effects)
    knowledge: tuple[str, ...] = KNOWLEDGE  # what the device-aware methods are told
    slide_amplitude: float = 0.0       # hand set-point sliding back and forth [m]; 0: fixed
    slide_frequency: float = 1.0       # [Hz]

    def __post_init__(self) -> None:
        for name in ('dt', 'device_mass', 'lever_length', 'max_force', 'duration',
                     'divergence_limit'):
            positive(name, getattr(self, name))
        positive_or_inf('max_passivation_force', self.max_passivation_force)
        for name in ('device_damping', 'velocity_cutoff_hz', 'hand_mass', 'hand_stiffness',
                     'hand_damping', 'approach_gap', 'velocity_threshold', 'energy_tolerance',
                     'energy_floor', 'amplitude_floor_counts', 'amplitude_floor'):
            non_negative(name, getattr(self, name))
        finite('hand_preload', self.hand_preload)
        non_negative('slide_amplitude', self.slide_amplitude)
        positive('slide_frequency', self.slide_frequency)
        for item in self.knowledge:
            if item not in KNOWLEDGE + CANDIDATES:
                raise ParameterError(f'unknown knowledge {item!r}; expected some of '
                                     f'{", ".join(KNOWLEDGE + CANDIDATES)}')
        finite('human_force', self.human_force)
        if self.energy_grace_samples < 0:
            raise ParameterError('energy_grace_samples must be >= 0, got '
                                 f'{self.energy_grace_samples!r}')
        if self.delay_samples < 0:
            raise ParameterError(f'delay_samples must be >= 0, got {self.delay_samples!r}')
        if not self.approach_velocities or any(v < 0 or not math.isfinite(v)
                                               for v in self.approach_velocities):
            raise ParameterError('approach_velocities must be finite, >= 0 and not empty, '
                                 f'got {self.approach_velocities!r}')
        if not 0.0 < self.window <= 0.5:
            raise ParameterError(f'window must be in (0, 0.5], got {self.window!r}')
        if not 0.0 < self.decay_ratio <= 1.0:
            raise ParameterError(f'decay_ratio must be in (0, 1], got {self.decay_ratio!r}')
        if self.effects.hand and self.hand_stiffness <= 0.0:
            raise ParameterError('the hand model needs hand_stiffness > 0')

    def with_(self, **changes: Any) -> 'Protocol':
        """A copy with some fields replaced."""
        return replace(self, **changes)

    def with_effects(self, **changes: bool) -> 'Protocol':
        """A copy with some effects switched."""
        return replace(self, effects=replace(self.effects, **changes))

    # Derived quantities, each honouring the effect switches.

    @property
    def resolution(self) -> float:
        """Encoder step at the end-effector [m], 0 when quantization is off."""
        return JOINT_RESOLUTION * self.lever_length if self.effects.quantization else 0.0

    @property
    def mass(self) -> float:
        """Moving mass: device plus hand [kg]."""
        return self.device_mass + (self.hand_mass if self.effects.hand else 0.0)

    @property
    def damping(self) -> float:
        """Physical device damping in effect [N·s/m]."""
        return self.device_damping if self.effects.device_damping else 0.0

    @property
    def setpoint(self) -> float:
        """The hand's fixed set-point r [m]."""
        return self.surface + self.hand_preload / self.hand_stiffness

    @property
    def passivation_cap(self) -> float:
        """Cap on ``|f_d|`` [N]: ``max_passivation_force``, never above ``max_force``."""
        # A controller guard, not a device effect: it stays when saturation is switched off.
        return min(self.max_passivation_force, self.max_force)

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description, with the derived values a reader needs."""
        d = asdict(self)
        d['approach_velocities'] = list(self.approach_velocities)
        d['knowledge'] = list(self.knowledge)
        d['derived'] = {'resolution_m': self.resolution, 'moving_mass_kg': self.mass,
                        'device_damping_n_s_per_m': self.damping,
                        'effects_label': self.effects.label(),
                        'joint_resolution_rad': JOINT_RESOLUTION}
        return d


def colgate_stiffness_limit(damping: float, virtual_damping: float, dt: float) -> float:
    """Largest K for which ``b > K T / 2 + |B|`` holds (Colgate & Schenkel 1997) [N/m].

    :param damping: physical damping b [N·s/m].
    :param virtual_damping: virtual damping B [N·s/m].
    :param dt: sample time T [s].
    """
    return max(0.0, 2.0 * (damping - abs(virtual_damping)) / dt)


@dataclass
class CaseResult:
    """One approach case of one grid point (see the module docstring for each figure)."""

    approach_velocity: float
    stable: bool
    energy_ok: bool
    decay_ok: bool
    diverged: bool
    steps: int
    min_energy_margin_j: float      # min_k (E_c,k + D_k + U_0 + tol_k); < 0 is a violation
    worst_generated_j: float        # max_k -(E_c,k + D_k) - U_0 (energy created, J)
    early_amplitude_m: float
    late_amplitude_m: float
    max_penetration_m: float
    rms_force_error_n: float
    rms_force_error_rel: float
    peak_passivation_force_n: float
    symmetry_index: float | None
    chatter_m: float                # sliding only: late p-p of position minus its 20-sample mean
    counters: dict[str, int]

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key, value in d.items():
            if isinstance(value, float) and not math.isfinite(value):
                d[key] = None
        return d


def make_passivator(protocol: Protocol, method: str) -> Passivator:
    """The controller of ``method``: device-blind (``*_blind``: the paper's, told only the
    memory resolution) or told what ``protocol.knowledge`` lists about the effects that are on.
    """
    p, fx = protocol, protocol.effects
    base, variant = method_variants()[method]
    guards = Guards(p.velocity_threshold, p.passivation_cap)
    if method.endswith('_blind'):
        return Passivator(p.dt, base, variant, guards, memory_resolution=p.resolution)
    known = p.knowledge
    return Passivator(
        p.dt, base, variant, guards, memory_resolution=p.resolution,
        command_delay=p.delay_samples if fx.delay and 'delay' in known else 0,
        max_effort=p.max_force if fx.saturation and 'saturation' in known else math.inf,
        prediction='acceleration' if 'acceleration_prediction' in known else 'velocity',
        encoder_resolution=p.resolution,
        velocity_cutoff_hz=p.velocity_cutoff_hz if fx.velocity_filter else 0.0,
        device_rules=[r for r in DEVICE_RULES + CANDIDATE_RULES if r in known])


#: Columns of a :func:`run_case` trace row.
TRACE_COLUMNS = ('k', 'penetration_m', 'encoder_penetration_m', 'force_n',
                 'passivation_force_n', 'energy_j', 'predicted_energy_j', 'reference_energy_j',
                 'true_energy_j')


def run_case(protocol: Protocol, stiffness: float, damping: float, method: str,
             approach_velocity: float,
             trace: list[tuple[float, ...]] | None = None) -> CaseResult:
    """Run one case: the wall ``K p + B dp/dt`` with ``method`` from one approach condition.

    :param stiffness: virtual stiffness K [N/m].
    :param damping: virtual damping B [N·s/m]; negative makes the wall active.
    :param method: a key of :func:`method_variants`.
    :param approach_velocity: [m/s]; 0 starts in resting contact.
    :param trace: if given, one row per sample is appended (:data:`TRACE_COLUMNS`): the true
        and the encoder's penetration, the force f[k] and f_d[k], the observed energy E[k],
        its prediction (eq. 8) and its reference, and the true wall energy E*[k] (the
        applied force's work along the true path up to k).
    """
    labels = method_variants()
    if method not in labels:
        raise ParameterError(f'unknown method {method!r}; expected one of '
                             f'{", ".join(labels)}')
    non_negative('stiffness', stiffness)
    finite('damping', damping)
    non_negative('approach_velocity', approach_velocity)
    p = protocol
    fx = p.effects
    dt, s = p.dt, p.surface
    env = make_environment('spring_damper', s, stiffness=stiffness, damping=damping)
    mass = p.mass
    k_h = p.hand_stiffness if fx.hand else 0.0
    b_h = p.hand_damping if fx.hand else 0.0
    r = p.setpoint if fx.hand else 0.0
    f_h = 0.0 if fx.hand else p.human_force
    resting = approach_velocity == 0.0
    if resting:
        # At rest, just touching the surface: the hand's preload then loads the wall.
        q0, v0 = s, 0.0
    else:
        q0, v0 = s - p.approach_gap, approach_velocity
    sliding = fx.hand and p.slide_amplitude > 0.0
    if sliding:
        w, amp = 2.0 * math.pi * p.slide_frequency, p.slide_amplitude

        def setpoint(t: float) -> tuple[float, float]:
            return r + amp * math.sin(w * t), amp * w * math.cos(w * t)
    else:
        def setpoint(t: float) -> tuple[float, float]:
            return r, 0.0
    plant = LinearPlant(dt, mass, p.damping, f_h, k_h, b_h, setpoint if fx.hand else None,
                        q0, v0)
    resolution = p.resolution
    device = SimulatedDevice(plant, dt, resolution,
                             p.max_force if fx.saturation else math.inf,
                             p.velocity_cutoff_hz if fx.velocity_filter else 0.0,
                             p.delay_samples if fx.delay else 0)
    pas = make_passivator(p, method)

    n = p.steps
    last = n - 1
    grace, violating = p.energy_grace_samples, 0
    half_m, half_kh = 0.5 * mass, 0.5 * k_h
    w_h, r_now = 0.0, r
    s0 = half_m * v0 * v0 + half_kh * (q0 - r) ** 2
    rel, floor = p.energy_tolerance, 0.5 * stiffness * resolution ** 2 + p.energy_floor
    limit = p.divergence_limit
    e_c = 0.0
    e_scale = 0.0
    min_margin = math.inf
    worst = -math.inf
    energy_ok, diverged = True, False
    q = q0

    def criterion(k: int, y: float, f: float) -> bool:
        """Divergence and the energy test after sample k (module docstring); True stops."""
        nonlocal q, e_c, e_scale, w_h, r_now, min_margin, worst, violating, energy_ok, diverged
        if trace is not None:
            trace.append((k, q - s, y - s, f, pas.passivation_force, pas.energy,
                          pas.predicted_energy, pas.reference_energy, e_c))
        q_next, v = plant.position, plant.velocity
        if not (math.isfinite(q_next) and math.isfinite(v) and abs(q_next - s) <= limit):
            diverged = True
            return True
        e_c += -device.applied * (q_next - q)
        if sliding:
            # The human's work through the moving set-point, exact at the samples: its
            # damper term over the sample (r' is held, as the plant holds it), and the jump
            # of the hand spring's energy when the set-point moves on at the sample.
            r_k, rd_k = setpoint(k * dt)
            r_next = setpoint((k + 1) * dt)[0]
            w_h += b_h * rd_k * (q_next - q) + half_kh * (
                (q_next - r_next) ** 2 - (q_next - r_k) ** 2)
            r_now = r_next
        q = q_next
        # E_c + D = S_0 + W - S, exact at the samples (module docstring).
        absorbed = s0 + f_h * (q - q0) + w_h - (half_m * v * v + half_kh * (q - r_now) ** 2)
        if abs(e_c) > e_scale:
            e_scale = abs(e_c)
        # Judged out of the wall (where it holds no energy) and at the end of the run; in
        # the sliding case, which never leaves the wall, at every sample (stricter).
        if sliding or q <= s or k == last:
            margin = absorbed + rel * e_scale + floor
            if margin < min_margin:
                min_margin = margin
            if -absorbed > worst:
                worst = -absorbed
            violating = violating + 1 if margin < 0.0 else 0
            if violating > grace or (violating and k == last):
                energy_ok = False
                return True
        else:
            violating = 0
        return False

    run = closed_loop(device, env, pas, n, after_step=criterion)
    steps = run.steps
    # The true states at the samples, and after the last one.
    qs = np.append(run.true_position, plant.position)
    vs = np.append(run.true_velocity, plant.velocity)
    applied, fds = run.applied_force, run.passivation_force

    pen = qs[:steps] - s
    c, ex = first_contact_span(pen)
    w = max(1, int(round(p.window * n)))
    if c is None:
        early = late = 0.0
    else:
        seg = qs[c:c + w]
        early = float(np.max(seg) - np.min(seg))
        tail = qs[max(c, steps + 1 - w):]
        late = float(np.max(tail) - np.min(tail))
    amp_floor = p.amplitude_floor_counts * resolution + p.amplitude_floor
    w_smooth = 20
    # A run stopped early has no late window: decay is then not demonstrated.
    decay_ok = steps == n and late <= max(p.decay_ratio * early, amp_floor)
    chatter = 0.0
    if sliding and steps > 2 * w_smooth:
        # The slide itself is slow: what a 20-sample moving average does not follow in the
        # late window is chatter. Judged like the decay floor (2 counts + 1 µm).
        smooth = np.convolve(qs, np.ones(w_smooth) / w_smooth, mode='same')
        resid = (qs - smooth)[max(w_smooth, steps + 1 - w):steps + 1 - w_smooth]
        chatter = float(np.max(resid) - np.min(resid)) if resid.size else 0.0
        decay_ok = steps == n and chatter <= amp_floor

    ideal = np.where(pen > 0.0, stiffness * pen + damping * vs[:steps], 0.0)
    contact = (pen > 0.0) | (applied != 0.0)
    if np.any(contact):
        err = applied[contact] - ideal[contact]
        rms_err = math.sqrt(float(np.mean(err * err)))
        rms_ideal = math.sqrt(float(np.mean(ideal[contact] ** 2)))
        rms_rel = rms_err / rms_ideal if rms_ideal > 0.0 else math.nan
    else:
        rms_err, rms_rel = 0.0, math.nan
    sym: float | None = None
    if not resting and c is not None:
        index, _ = symmetry(pen, applied, c, ex if ex is not None else steps)
        sym = index if math.isfinite(index) else None
    return CaseResult(
        approach_velocity=approach_velocity,
        stable=energy_ok and decay_ok and not diverged,
        energy_ok=energy_ok, decay_ok=decay_ok, diverged=diverged, steps=steps,
        min_energy_margin_j=min_margin, worst_generated_j=worst,
        early_amplitude_m=early, late_amplitude_m=late,
        max_penetration_m=float(np.max(pen)) if pen.size else 0.0,
        rms_force_error_n=rms_err, rms_force_error_rel=rms_rel,
        peak_passivation_force_n=float(np.max(np.abs(fds))) if fds.size else 0.0,
        symmetry_index=sym,
        chatter_m=chatter,
        counters={'passivation': pas.passivation_count,
                  'velocity_guard': pas.velocity_guard_count,
                  'force_guard': pas.force_guard_count,
                  'energy_band': pas.band_count,
                  'force_bound': pas.bound_count,
                  'saturation': device.saturation_count,
                  'steps': steps})


def _worst(values: list[float | None]) -> float | None:
    finite_values = [v for v in values if v is not None and math.isfinite(v)]
    return max(finite_values) if finite_values else None


def evaluate_point(protocol: Protocol, stiffness: float, damping: float,
                   method: str) -> dict[str, Any]:
    """All approach cases of one grid point, and its verdict and worst-case transparency.

    :returns: a JSON-ready dict: ``stiffness``, ``damping``, ``method``, ``stable`` (every
        case stable), ``rms_force_error_n``, ``rms_force_error_rel``,
        ``peak_passivation_force_n``, ``symmetry_index`` (worst over the cases; symmetry over
        the approach cases only) and ``cases`` (:class:`CaseResult` dicts).
    """
    cases = [run_case(protocol, stiffness, damping, method, v)
             for v in protocol.approach_velocities]
    return {
        'stiffness': float(stiffness),
        'damping': float(damping),
        'method': method,
        'stable': all(c.stable for c in cases),
        'rms_force_error_n': _worst([c.rms_force_error_n for c in cases]),
        'rms_force_error_rel': _worst([c.rms_force_error_rel for c in cases]),
        'peak_passivation_force_n': _worst([c.peak_passivation_force_n for c in cases]),
        'symmetry_index': _worst([c.symmetry_index for c in cases]),
        'cases': [c.to_dict() for c in cases],
    }


def largest_stable_stiffness(points: list[dict[str, Any]], method: str,
                             damping: float = 0.0) -> float | None:
    """Largest K of the grid below which every K at ``damping`` is stable for ``method``.

    Contiguous from the smallest stiffness, so an isolated stable point above an unstable one
    does not count. None if even the smallest is unstable.
    """
    row = sorted((pt['stiffness'], pt['stable']) for pt in points
                 if pt['method'] == method and pt['damping'] == damping)
    best: float | None = None
    for k, ok in row:
        if not ok:
            break
        best = k
    return best
