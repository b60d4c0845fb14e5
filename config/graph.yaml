# The one description of the edcc_ros graph. launch/edcc.launch.py and scripts/run_experiment
# both read it, so a ROS install and the pip-only set-up start the same nodes.
#   name:        node name (and the key of its parameters in config/edcc_ros.yaml)
#   executable:  what `ros2 run edcc_ros <executable>` runs
#   node:        module:Class, for running every node in one process (--composed)
#   role:        device | environment | passivation (a device is the sim or the driver)
nodes:
  - name: sim_device
    executable: sim_device
    node: edcc_ros.nodes.sim_device:SimDevice
    role: device
  - name: virtual_environment
    executable: virtual_environment
    node: edcc_ros.nodes.virtual_environment:VirtualEnvironment
    role: environment
  - name: passivation
    executable: passivation
    node: edcc_ros.nodes.passivation:PassivationNode
    role: passivation
  # Replaces sim_device when the device is real hardware or the emulator
  # (run_experiment --device emulator|serial, `ros2 launch edcc_ros edcc.launch.py
  # device:=driver port:=...`); both then run the loop's three nodes in one process
  # (`compose virtual_environment passivation device_driver`) with config/hardware.yaml.
  - name: device_driver
    executable: device_driver
    node: edcc_ros.nodes.device_driver:DeviceDriver
    role: device
    hardware: true
