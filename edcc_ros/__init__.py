"""edcc_ros: error-domain conservativity control (EDCC) and TDPA for 1-DOF haptic devices.

``edcc_ros.core`` is the algorithm and physics, free of ROS; ``edcc_ros.nodes`` adapts it to
ROS 2; ``edcc_ros.tools`` holds the command-line programs (reproduction, analysis).
"""

__version__ = '0.1.0'
