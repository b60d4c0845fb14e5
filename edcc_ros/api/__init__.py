"""The public library the command-line tools are thin over (as ros2cli's ``ros2param.api``).

- :mod:`edcc_ros.api.experiment`: run the graph on a scenario and write ``metrics.json``;
  the collector, the process environment and CPU accounting the benchmarks share;
- :mod:`edcc_ros.api.experiment_args`: the checked command line of an experiment (pure);
- :mod:`edcc_ros.api.bags`: read recorded bags into run records (no rclpy);
- :mod:`edcc_ros.api.paper`: the paper's simulations, their metrics and figures (no rclpy);
- :mod:`edcc_ros.api.tables`, :mod:`edcc_ros.api.plotting`: the summary table and figures.

A tool in :mod:`edcc_ros.tools` parses its arguments, calls these and prints; no tool imports
another. The submodules are imported on demand: this package pulls in neither rclpy nor
rosbags by itself.
"""
