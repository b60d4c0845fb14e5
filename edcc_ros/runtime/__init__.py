"""The ROS-side plumbing the nodes share.

The in-process transport, the graph description and its parameters, launching, real-time
priority, the stop flag, the CDR encoder and the bag writer.
"""
