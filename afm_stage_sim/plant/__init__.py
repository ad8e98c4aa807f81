"""The virtual stage: rod actuator, sensor, amplifier, drift and field waveforms, ROS-free."""
