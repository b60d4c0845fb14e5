"""config/fastdds_shm.xml: what the graph's processes use for DDS (docs/performance.md).

A reliable reader that stalls (a loaded machine, a garbage collection) loses what arrives
while its shared-memory port is full; the writer repairs it only after its next periodic
heartbeat. Fast DDS's default period is 3 s, longer than the 2 s a node then waited at the
end of a run for its observers' acknowledgements, and a full suite lost the last ~160 joint
states of a lockstep run from the bag that way. The profile's period is 50 ms.
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from edcc_ros.nodes.common import ACK_TIMEOUT_S
from timing_reference import load_bound

ROOT = Path(__file__).resolve().parents[1]
PROFILE = ROOT / 'config' / 'fastdds_shm.xml'
NS = '{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}'


def repair_time(count: int = 3000) -> float:
    """Seconds from resuming a stalled reader to its having all ``count`` messages."""
    env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE))
    proc = subprocess.run([sys.executable, str(ROOT / 'test' / 'dds_repair_probe.py'),
                           'writer', str(count)], capture_output=True, text=True,
                          timeout=60.0, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return float(proc.stdout.split()[-1])


@pytest.mark.unit
def test_every_writer_heartbeats_at_least_every_100_ms() -> None:
    writer, = ET.parse(PROFILE).getroot().iter(f'{NS}data_writer')
    assert writer.get('is_default_profile') == 'true'
    period = writer.find(f'{NS}times/{NS}heartbeatPeriod')
    assert period is not None
    seconds = int(period.findtext(f'{NS}sec', '0')) + \
        int(period.findtext(f'{NS}nanosec', '0')) * 1e-9
    assert 0.0 < seconds <= 0.1


@pytest.mark.unit
def test_every_participant_announces_itself_at_least_every_half_second() -> None:
    # With Fast DDS's 3 s a per-node run started up to 3 s later (docs/performance.md).
    participant, = ET.parse(PROFILE).getroot().iter(f'{NS}participant')
    period = participant.find(f'{NS}rtps/{NS}builtin/{NS}discovery_config/'
                              f'{NS}leaseAnnouncement')
    assert period is not None
    seconds = int(period.findtext(f'{NS}sec', '0')) + \
        int(period.findtext(f'{NS}nanosec', '0')) * 1e-9
    assert 0.0 < seconds <= 0.5


@pytest.mark.system
def test_a_stalled_reader_is_repaired_within_a_fraction_of_the_end_of_run_wait() -> None:
    # Measured: 0.23-0.38 s with the profile's 50 ms heartbeat, 5.8-6.2 s with Fast DDS's
    # default 3 s. Besides the heartbeat the repair is a Python reader taking 3000 messages,
    # which load slows as it slows a reference measured beside it: the bounds are for an
    # idle machine, times that slowdown (timing_reference.py).
    took = repair_time()
    factor = load_bound(took, 1.5) / 1.5
    assert took < 1.5 * factor, f'{took:.2f} s, slowdown {factor:.2f}'
    assert took < ACK_TIMEOUT_S / 2 * factor
