"""The pure side of a real device: serial protocol, joint conversion, safety, driver loop.

Nothing here imports rclpy or pyserial; ``edcc_ros.drivers`` holds the I/O backends and
``edcc_ros.nodes.device_driver`` the ROS node.
"""
