# Overrides for a real device (or the emulator) driven by device_driver, on top of
# edcc_ros.yaml:  --params-file config/edcc_ros.yaml --params-file config/hardware.yaml
# The driver makes the delay between a sample and the force answering it exactly
# command_delay samples (timed commands); the passivation must predict across the same delay,
# know that a sample it had no time to answer gets zero force, and predict with the forces
# the actuator can apply (docs/device-driver.md, "Timed commands"). edcc_ros.graph.use_hardware
# sets the same values for run_experiment --device emulator|serial.
passivation:
  ros__parameters:
    mode: realtime
    command_delay: 2            # [samples] = device_driver's command_delay
    unanswered: zero
    prediction: acceleration
    max_effort: 2.0             # [N·m or N] = device_driver's max_effort
    memory_resolution: 0.00015339807878856412  # [rad] the encoder resolution below
    encoder_resolution: 0.00015339807878856412  # [rad] the same: the device rules use it
virtual_environment:
  ros__parameters:
    mode: realtime
device_driver:
  ros__parameters:
    command_delay: 2
    max_effort: 2.0             # [N·m or N]
    pulses_per_rev: 1024
    decoding: 4
    transmission_ratio: 10.0    # resolution 2 pi / (1024 * 4 * 10) rad
