"""Shared test set-up: DDS stays on this host, on a domain of this test run's own."""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# 1..101 keeps Fast DDS ports out of the ephemeral range; the pid separates parallel runs.
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 101))
os.environ.setdefault('MPLBACKEND', 'Agg')
