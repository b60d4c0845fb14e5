"""The 3-axis firmware sketch (NUM_AXES 3, protocol version 3) against the 3-axis emulator.

As test/test_firmware.py for one axis: the same HELLO, then a random stream of held, timed,
late and disabling COMMAND_N frames, LIMITS (with commands beyond them), 1-axis COMMANDs the
device must reject, and silences that trip the watchdog, over more than 2^16 samples; every
SAMPLE_N of the two must agree in what each axis applied and in its status flags.
"""

import random

from edcc_ros.core.device.conversion import conversion_for
from edcc_ros.core.device.protocol import (CommandNFrame, device_receives_n, encode_command,
                                           encode_hello, encode_limits, FrameDecoder, Hello,
                                           HELLO_ACK_N, host_receives_n, SAMPLE_N, SampleN,
                                           STATUS_ENABLED, STATUS_LATE, STATUS_LIMITED,
                                           STATUS_MISSED, STATUS_RX_ERROR, STATUS_WATCHDOG)
from edcc_ros.core.plants import LinearPlant
from edcc_ros.drivers.emulator import DeviceEmulator
from test_firmware import sketch_output

AXES = 3
FLAGS = (STATUS_ENABLED | STATUS_WATCHDOG | STATUS_MISSED | STATUS_LATE | STATUS_LIMITED
         | STATUS_RX_ERROR)
TICKS = 70_000


class Captured(DeviceEmulator):
    """The 3-axis emulator without a port: what it would write is kept."""

    def __init__(self):
        super().__init__([LinearPlant(1e-3, 0.1) for _ in range(AXES)],
                         [conversion_for(1e-4, 1.0)] * AXES, hold=True)
        self.out = bytearray()

    def _write(self, data):
        self.out += data


def host_script(seed):
    """(time [us], bytes) events, as test_firmware.host_script, in version 3."""
    rng = random.Random(seed)
    frame = CommandNFrame(AXES)
    events = [(0, encode_hello(Hello(3, 1000, 50)))]
    seq = silent = 0
    for t in range(TICKS):
        tick_us = 1000 * (t + 1)
        if silent:
            silent -= 1
        elif rng.random() < 0.002:
            silent = 80
        else:
            for i in range(rng.choice((0, 1, 1, 1, 2, 3))):
                seq += 1
                r = rng.random()
                values = [rng.randint(-32767, 32767) for _ in range(AXES)]
                if r < 0.01:
                    data = encode_limits([rng.randint(0, 32767) for _ in range(AXES)])
                elif r < 0.015:
                    data = encode_command(seq, True, values[0])          # 1-axis: rejected
                elif r < 0.06:
                    data = bytes(frame.pack(seq, True, values))          # held
                elif r < 0.08:
                    data = bytes(frame.pack(seq, False, [0] * AXES))     # disable
                else:                                                    # timed
                    data = bytes(frame.pack(seq, True, values,
                                            (t + rng.randint(-3, 9)) & 0xFFFF))
                events.append((tick_us - 500 + 100 * i, data))
        events.append((tick_us, b''))
    return events


def frames(data):
    dec = FrameDecoder(host_receives_n(AXES))
    dec.feed(bytes(data))
    out = []
    sample = SampleN(AXES)
    while (f := dec.next_frame()) is not None:
        if f[0] == SAMPLE_N:
            s = sample.decode(f[1])
            out.append((s.seq, tuple(s.applied), s.status & FLAGS, s.last_command_seq))
        else:
            out.append((f[0], f[1]))
    return out


def run_emulator(events):
    emu = Captured()
    dec = FrameDecoder(device_receives_n(AXES))
    for us, data in events:
        if data:
            dec.feed(data)
            while (f := dec.next_frame()) is not None:
                emu._handle(f[0], f[1], us * 1e-6)
        else:
            emu._tick(us * 1e-6)
    return frames(emu.out)


def test_the_3_axis_sketch_applies_and_flags_every_interval_as_the_emulator(tmp_path):
    events = host_script(seed=5)
    emulator = run_emulator(events)
    sketch = frames(sketch_output(events, tmp_path, (f'NUM_AXES={AXES}',)))
    assert emulator[0][0] == HELLO_ACK_N and len(emulator) == TICKS + 1
    status = [s[2] for s in emulator[1:]]
    for flag in (STATUS_MISSED, STATUS_LATE, STATUS_WATCHDOG, STATUS_LIMITED,
                 STATUS_RX_ERROR):
        assert sum(s & flag != 0 for s in status) > 100, flag
    # Every axis drives, each with its own command.
    for j in range(AXES):
        assert sum(s[1][j] != 0 for s in emulator[1:]) > TICKS // 4
    assert sum(len(set(s[1])) == AXES for s in emulator[1:]) > TICKS // 4
    assert emulator[-1][0] == (TICKS - 1) & 0xFFFF
    first = next((i for i, (a, b) in enumerate(zip(emulator, sketch)) if a != b), None)
    assert first is None and len(sketch) == len(emulator), \
        (first, emulator[first - 3:first + 3] if first else len(sketch))
