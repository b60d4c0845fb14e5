"""ROS 2 adapters over the core: one class per node, one main() per executable."""
