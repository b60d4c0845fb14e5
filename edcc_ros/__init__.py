"""edcc_ros: error-domain conservativity control (EDCC) and TDPA for 1-DOF haptic devices.

``edcc_ros.core`` is the algorithm and physics, free of ROS; ``edcc_ros.nodes`` adapts it to
ROS 2 over the plumbing in ``edcc_ros.runtime``; ``edcc_ros.drivers`` holds the host-side
device backends and the device emulator; ``edcc_ros.api`` is the library the command-line
programs in ``edcc_ros.tools`` are thin over (reproduction, experiments, analysis).
"""

__version__ = '0.1.0'
