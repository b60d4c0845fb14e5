"""Protocol version 3 (N axes): frames, version negotiation with 1-axis devices and hosts, the
N-joint driver core, and the 3-DOF emulator behind a pty (docs/serial-protocol.md)."""

import math
import time

from edcc_ros.core.cartesian import make_cartesian_environment
from edcc_ros.core.device.backend import Backend, DeviceSample, LinkError
from edcc_ros.core.device.conversion import conversion_for, JointConversion
from edcc_ros.core.device.driver import DriverConfig, DriverCore
from edcc_ros.core.device.protocol import (COMMAND, COMMAND_FULL_SCALE, COMMAND_N, CommandN,
                                           CommandNFrame, decode_hello_n, decode_limits,
                                           DEVICE_RECEIVES, device_receives_n, encode_command,
                                           encode_frame, encode_hello, encode_hello_n,
                                           encode_limits, encode_sample, FrameDecoder, GOODBYE,
                                           Hello, HELLO, HELLO_ACK, HELLO_ACK_N, HelloN,
                                           host_receives_n, HOST_RECEIVES, LIMITS, MAX_AXES,
                                           MAX_PAYLOAD, Sample, SAMPLE, SAMPLE_N, SampleN,
                                           SampleNFrame, STATUS_ENABLED, STATUS_LIMITED,
                                           STATUS_MISSED, STATUS_WATCHDOG)
from edcc_ros.core.multidof_scenarios import get_nd_scenario
from edcc_ros.core.plants import LinearPlant
from edcc_ros.drivers.emulator import (DeviceEmulator, device_energy_n, driver_parameters,
                                       nd_scenario_emulator)
from edcc_ros.drivers.serial_backend import SerialBackend, to_wire
import pytest
from graph_helpers import collector_frozen
from serial_fakes import FakePort


@pytest.mark.unit
def test_the_version_2_frames_are_byte_for_byte_those_of_before():
    """Golden bytes, taken from the codec before version 3 existed."""
    assert encode_hello(Hello(2, 1000, 50)).hex() == 'a55a010502e8033200a375'
    assert encode_hello(Hello(2, 1000, 50), ack=True).hex() == 'a55a810502e80332005ade'
    assert encode_command(70000, True, -12345).hex() == 'a55a0207701101c7cf00005680'
    assert encode_command(5, True, 32000, apply_at=65537).hex() == \
        'a55a0207050003007d01001027'
    assert encode_command(9, False, 0).hex() == 'a55a020709000000000000c132'
    assert encode_sample(Sample(65535, 2 ** 32 - 1, -123456, -32767, 0x25, 7)).hex() == \
        'a55a820fffffffffffffc01dfeff0180250700269c'
    assert encode_frame(GOODBYE).hex() == 'a55a03005c48'


@pytest.mark.unit
def test_version_3_frames_round_trip_and_fit_the_payload_limit():
    assert len(encode_hello_n(HelloN(3, 1000, 50, MAX_AXES))) - 6 == 6
    assert decode_hello_n(bytes(encode_hello_n(HelloN(3, 1000, 50, 3))[4:-2])) == \
        HelloN(3, 1000, 50, 3)
    for axes in range(1, MAX_AXES + 1):
        assert device_receives_n(axes)[COMMAND_N] <= MAX_PAYLOAD
        assert host_receives_n(axes)[SAMPLE_N] <= MAX_PAYLOAD
    with pytest.raises(ValueError, match='1..6 axes'):
        CommandNFrame(MAX_AXES + 1)
    frame = CommandNFrame(3)
    dev = FrameDecoder(device_receives_n(3))
    # seq wraps, commands clip to full scale, apply_at wraps: as the 1-axis COMMAND.
    dev.feed(bytes(frame.pack(70000, True, [99999, -5, -40000], apply_at=65537)))
    dev.feed(encode_limits([100, 40000, 0]))
    t, payload = dev.next_frame()
    assert t == COMMAND_N
    c = CommandN(3).decode(payload)
    assert (c.seq, c.enable, c.timed, c.apply_at) == (70000 & 0xFFFF, True, True, 1)
    assert c.command == [COMMAND_FULL_SCALE, -5, -COMMAND_FULL_SCALE]
    t, payload = dev.next_frame()
    assert t == LIMITS and decode_limits(payload) == [100, COMMAND_FULL_SCALE, 0]
    # The reused frame is rewritten whole: a held zero after a timed command.
    dev.feed(bytes(frame.pack(7, False, [0, 0, 0])))
    c = CommandN(3).decode(dev.next_frame()[1])
    assert (c.enable, c.timed, c.apply_at, c.command) == (False, False, 0, [0, 0, 0])
    host = FrameDecoder(host_receives_n(3))
    host.feed(bytes(SampleNFrame(3).pack(65535, 2 ** 32 - 1, 0x41, 9, [-2 ** 31, 0, 2 ** 31 - 1],
                                         [-32767, 1, 32767])))
    t, payload = host.next_frame()
    s = SampleN(3).decode(payload)
    assert t == SAMPLE_N and (s.seq, s.timestamp_us, s.status, s.last_command_seq) == \
        (65535, 2 ** 32 - 1, 0x41, 9)
    assert s.counts == [-2 ** 31, 0, 2 ** 31 - 1] and s.applied == [-32767, 1, 32767]
    # A 2-axis SAMPLE_N is not a 3-axis one: a framing error, never misread.
    host.feed(bytes(SampleNFrame(2).pack(1, 1, 0, 0, [1, 2], [3, 4])))
    assert host.next_frame() is None and host.frame_errors == 1
    # A device of today does not take the new frames.
    old = FrameDecoder(DEVICE_RECEIVES)
    old.feed(bytes(frame.pack(1, True, [1, 2, 3])))
    assert old.next_frame() is None and old.frame_errors == 1


class Linked(FakePort):
    """A serial port wired to an emulator without a pty or its thread: the test ticks the
    device (``tick``) and both directions' bytes are kept."""

    def __init__(self, emulator):
        super().__init__()
        self.emu = emulator
        self.dec = FrameDecoder(emulator._decoder._accepted)
        self.to_device = bytearray()
        self.to_host = bytearray()
        self.now = 0.0
        emulator._write = self._from_device
        emulator._t0 = 0.0

    def _from_device(self, data):
        self.to_host += data
        self.rx += data

    def _receive(self, data):
        self.to_device += data
        self.dec.feed(data)
        while (f := self.dec.next_frame()) is not None:
            self.emu._handle(f[0], f[1], self.now)

    def tick(self):
        self.now += 1e-3
        self.emu._tick(self.now)


def _session(protocol, version=None):
    emu = DeviceEmulator(LinearPlant(1e-3, 0.1), conversion_for(1e-5, 1.0), hold=True,
                         version=version)
    link = Linked(emu)
    backend = SerialBackend('linked', protocol=protocol, serial_factory=lambda p, b: link)
    desc = backend.open(1e-3, 0.05)
    start_dev, start_host = len(link.to_device), len(link.to_host)
    for k in range(20):
        link.tick()
        s = backend.read_sample(0.01)
        assert s is not None and s.seq == k
        backend.write_command(True, 0.25 * (k % 3 - 1), apply_at=k + 2 if k > 5 else -1)
    backend.close()
    return desc, backend, emu, bytes(link.to_device[start_dev:]), \
        bytes(link.to_host[start_host:]), bytes(link.to_device[:start_dev])


@pytest.mark.unit
@pytest.mark.parametrize('device_version', [None, 3])
def test_a_version_3_host_runs_a_1_axis_device_on_the_version_2_frames(device_version):
    """Against today's device (version 2 only) and a 1-axis device of version 3, a host of
    version 3 ends up on the version 2 frames: after the handshake every byte either way is
    the one a host of version 2 exchanges."""
    desc2, b2, _, dev2, host2, hs2 = _session('2', device_version)
    desc3, b3, emu, dev3, host3, hs3 = _session('3', device_version)
    if device_version is None:
        assert 'protocol v2' in desc3 and b3.version == 2 and b3.axes == 1
        assert (dev3, host3) == (dev2, host2)
        # The one difference is the first HELLO: version 3, answered with version 2, then
        # the version 2 HELLO a host of version 2 sends.
        assert hs3 == encode_hello(Hello(3, 1000, 50)) + hs2
        assert emu.rejected == 0
    else:
        # A device of version 3 serves version 3 to a host of 3, even with one axis.
        assert 'protocol v3, 1 axes' in desc3 and b3.version == 3
        assert 'protocol v2' in desc2 and (b2.version, b2.axes) == (2, 1)
    assert len(dev2) > 20 * 13 and b2.sequence.skipped == b3.sequence.skipped == 0


@pytest.mark.unit
def test_version_2_host_and_a_3_axis_device_refuse_each_other_clearly():
    emu = nd_scenario_emulator('wall_3d_slide', hold=True)
    link = Linked(emu)
    backend = SerialBackend('linked', protocol='2', serial_factory=lambda p, b: link)
    with pytest.raises(LinkError, match='device speaks protocol version 3, driver 2$'):
        backend.open(1e-3, 0.05)
    assert emu.handshakes == 0 and not emu._streaming
    # The same device with a host of version 3: three axes.
    backend = SerialBackend('linked', serial_factory=lambda p, b: link)
    assert 'protocol v3, 3 axes' in backend.open(1e-3, 0.05) and backend.axes == 3
    # A driver set up for one joint refuses a 3-axis device, with the reason.
    core = DriverCore(backend, JointConversion(), DriverConfig())
    assert not core.connect() and 'device has 3 axes, the driver 1 joints' in core.link_message


class MemoryN(Backend):
    """An N-axis device in memory that applies each held command at the next sample."""

    timed_commands = True

    def __init__(self, axes):
        self.axes = axes
        self.sent = []
        self.limits = None
        self.counts = [0] * axes
        self.seq = 0
        self._applied = [0.0] * axes

    def open(self, sample_period, watchdog):
        return 'memory'

    def read_sample(self, timeout):
        s = DeviceSample(self.seq, 0, self.counts[0], self._applied[0], 0, 0,
                         list(self.counts), list(self._applied))
        enable, cmd, _ = self.sent[-1] if self.sent else (False, [0.0] * self.axes, -1)
        self._applied = [c if enable else 0.0 for c in cmd]
        self.seq += 1
        return s

    def write_commands(self, enable, commands, apply_at=-1):
        self.sent.append((enable, list(commands), apply_at))

    def write_command(self, enable, command, apply_at=-1):
        raise AssertionError('an N-axis driver sends write_commands')

    def set_limits(self, limits):
        self.limits = list(limits)

    def close(self):
        pass


@pytest.mark.unit
def test_n_joint_driver_converts_saturates_and_zeroes_every_joint():
    convs = [JointConversion(max_effort=1.0), JointConversion(1000, 4, 5.0, -1, 7, 0.05, 5.0,
                                                              0.5),
             JointConversion(2048, 2, 1.0, 1, 0, 0.1, 2.0, 0.2)]
    backend = MemoryN(3)
    t = [0]
    mono = [0.0]

    def step(answer=None):
        t[0] += 1_000_000
        mono[0] += 1e-3
        r = core.run_once()
        if answer is not None:
            return r, core.on_command(r.stamp_ns, answer)
        return r, None
    core = DriverCore(backend, convs, DriverConfig(command_timeout=0.005, auto_enable=True),
                      clock=lambda: t[0], monotonic=lambda: mono[0])
    assert core.connect() and core.joints == 3
    # The device's own limits are the driver's saturation, per joint.
    assert backend.limits == pytest.approx([c.effort_limit / c.full_scale_effort
                                            for c in convs])
    backend.counts = [100, 7, -3]
    r, _ = step()
    assert r.joint_counts == [100, 7, -3] and r.counts == 100
    assert r.positions == pytest.approx([c.position(k)
                                         for c, k in zip(convs, (100, 7, -3))])
    assert r.positions[1] == 0.0 and r.position == r.positions[0]
    # Each joint saturates at its own limit; the command leaves whole.
    r, verdict = step([5.0, 0.3, -9.0])
    assert verdict == 'ok' and core.saturation_count == 2
    enable, sent, _ = backend.sent[-1]
    assert enable and sent == pytest.approx([convs[0].command(1.0)[0],
                                             convs[1].command(0.3)[0],
                                             convs[2].command(-0.2)[0]])
    step([5.0, 0.3, -9.0])
    r, _ = step([5.0, 0.3, -9.0])
    assert r.efforts == pytest.approx([1.0, 0.3, -0.2])   # what the device applied
    # One bad effort drops the whole command; so does a wrong count.
    assert step([0.1, math.nan, 0.0])[1] == 'dropped'
    assert step([0.1, 0.1])[1] == 'dropped' and step(0.1)[1] == 'dropped'
    # The command watchdog zeroes every joint at once.
    for _ in range(8):
        step()
    enable, sent, _ = backend.sent[-1]
    assert not enable and sent == [0.0, 0.0, 0.0] and core.safety.fault.startswith('command')
    r, _ = step()
    assert r.efforts == [0.0, 0.0, 0.0]
    # Homing sets every joint's zero at its own count.
    core.set_enabled(False)
    assert core.set_zero()[0]
    assert [c.zero_offset_counts for c in core.conversions] == [100, 7, -3]
    r, _ = step()
    assert r.positions == [0.0, 0.0, 0.0]
    assert core.status()['joints'] == 3


@pytest.mark.unit
def test_the_emulator_clips_to_its_limits_and_says_so():
    emu = nd_scenario_emulator('wall_3d_slide', hold=True)
    link = Linked(emu)
    backend = SerialBackend('linked', serial_factory=lambda p, b: link)
    backend.open(1e-3, 0.05)
    backend.set_limits([0.5, 1.0, 0.0])
    assert emu.limits == [to_wire(0.5), COMMAND_FULL_SCALE, 0]
    backend.write_commands(True, [0.75, -0.75, 0.25])
    link.tick()
    link.tick()
    # Flagged in the next SAMPLE; reported applied by the one that ends the interval.
    assert backend.read_sample(0.01).status & STATUS_LIMITED and emu.limited == 2
    s = backend.read_sample(0.01)
    assert s.axis_applied == pytest.approx([to_wire(0.5) / COMMAND_FULL_SCALE,
                                            to_wire(-0.75) / COMMAND_FULL_SCALE, 0.0])
    assert not s.status & STATUS_LIMITED


@pytest.mark.system
def test_three_axes_over_a_pty_timed_commands_and_watchdogs_zero_every_axis(tmp_path):
    """The driver core, the serial backend and the 3-DOF emulator (wall_3d_slide's device and
    hand) over a pty, with a Cartesian wall rendered on the host: every interval gets the
    timed command computed for it, on all three axes, or zero; a silent host trips the
    device watchdog, which zeroes all three axes; the host's command watchdog latches."""
    sc = get_nd_scenario('wall_3d_slide')
    # Softer than the scenario's 18 kN/m: without passivation the contact must stay bounded.
    env = make_cartesian_environment('plane', 3, **{**sc.environment_params,
                                                    'stiffness': 1000.0})
    emu = nd_scenario_emulator('wall_3d_slide', link=str(tmp_path / 'dev'), watchdog_ms=50)
    emu.open_port()
    with collector_frozen():
        emu.start()
        backend = SerialBackend(emu.port, handshake_timeout='2.0')
        delay = 2
        core = DriverCore(backend, emu.conversions,
                          DriverConfig(command_delay=delay, auto_enable=True, command_timeout=0.05,
                                       device_watchdog=0.05))
        contact = env.new_contact()
        sent = {}            # seq answered -> wire commands
        seen = {}            # seq -> (status, wire applied)
        effort = [0.0, 0.0, 0.0]
        try:
            deadline = time.monotonic() + 10.0
            while len(seen) < 700 and time.monotonic() < deadline:
                r = core.run_once()
                if r is None:
                    continue
                s = backend._dev_sample
                seen[s.seq] = (s.status, [round(a * COMMAND_FULL_SCALE) for a in s.axis_applied])
                env.evaluate(r.positions, r.velocities, contact)
                for j in range(3):
                    effort[j] = -contact.force[j]
                core.on_command(r.stamp_ns, effort)
                sent[s.seq] = [to_wire(c.command(e)[0]) for c, e in zip(core.conversions, effort)]
            assert 'protocol v3, 3 axes' in core.device_description
            assert emu.limits == [to_wire(c.effort_limit / c.full_scale_effort)
                                  for c in emu.conversions]
            # The hand pressed into the oblique wall: every axis pushed back.
            pushed = [max(abs(v[j]) for _, v in seen.values()) for j in range(3)]
            assert min(pushed) > 100, pushed
            # Sample k reports [k-1, k], which got the answer to sample k-1-D, or zero (MISSED).
            checked = exact = 0
            for k, (status, applied) in seen.items():
                answered = k - 1 - delay
                if answered not in sent or k - 1 not in seen:
                    continue
                checked += 1
                if applied == sent[answered]:
                    exact += 1
                else:
                    # Zero: no timed command in time (MISSED), or a host stall tripped the
                    # device's watchdog.
                    assert applied == [0, 0, 0] and status & (STATUS_MISSED | STATUS_WATCHDOG), \
                        (k, applied, status)
            # Exercised (at any load: how many were in time depends on it; each that was not is
            # zero with MISSED, checked above).
            assert checked > 500 and exact > 0, (exact, checked)
            assert emu.limited == 0 and emu.rejected == 0
            # The host goes silent while the motor is energised: the device zeroes every axis.
            assert any(emu.sample_applied[-3:])
            trips, host_trips = emu.watchdog_trips, core.device_watchdog_trips
            silent = time.monotonic() + 2.0
            while emu.watchdog_trips == trips and time.monotonic() < silent:
                time.sleep(0.005)
            assert emu.watchdog_trips == trips + 1
            tripped = len(emu.sample_counts) // 3
            while len(emu.sample_counts) // 3 < tripped + 3:
                time.sleep(0.001)
            assert list(emu.sample_applied[3 * (tripped + 1):3 * (tripped + 3)]) == [0] * 6
            # The host wakes up and sees the device's watchdog. Its controller stays silent: the
            # host's command watchdog latches (a sample unanswered for command_timeout), and
            # every joint stays at zero, disabled.
            flagged = []
            latched = time.monotonic() + 2.0
            while not core.safety.fault and time.monotonic() < latched:
                r = core.run_once()
                if r is not None and backend._dev_sample.status & STATUS_WATCHDOG:
                    flagged.append(list(r.efforts))
            assert core.device_watchdog_trips == host_trips + 1 and len(flagged) >= 2
            assert all(e == [0.0, 0.0, 0.0] for e in flagged[1:])
            assert core.safety.fault.startswith('command watchdog')
            after = 0
            while after < 5 and time.monotonic() < latched + 2.0:
                r = core.run_once()
                if r is not None:
                    after += 1
                    assert r.efforts == [0.0] * 3
                    assert not backend._dev_sample.status & STATUS_ENABLED
            assert after == 5
            _, energy = device_energy_n(emu)
            assert len(energy) == len(emu.sample_counts) // 3 and all(map(math.isfinite, energy))
            params = driver_parameters(emu)
            assert params['joint_names'] == "['x','y','z']"
            assert params['max_effort_per_joint'].count(',') == 2
        finally:
            core.shutdown()
            emu.stop()
    # The session ended with zero on every axis and a GOODBYE.
    assert not any(emu.sample_applied[-3:])
    assert [r.command for r in emu.commands()[-1:]] == [0] and not emu._streaming


@pytest.mark.unit
def test_frame_types_stay_distinct():
    types = [HELLO, COMMAND, GOODBYE, HELLO_ACK, SAMPLE, COMMAND_N, LIMITS, HELLO_ACK_N,
             SAMPLE_N]
    assert len(set(types)) == len(types)
    assert all(t & 0x80 for t in (HELLO_ACK, SAMPLE, HELLO_ACK_N, SAMPLE_N))
    assert not any(t & 0x80 for t in (HELLO, COMMAND, GOODBYE, COMMAND_N, LIMITS))
    assert set(HOST_RECEIVES) <= set(host_receives_n(3))
