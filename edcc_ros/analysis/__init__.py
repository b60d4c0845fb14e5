"""Studies and analysis over the core: pure (no rclpy), but not the controller."""
