"""The homogenized energy model of PZT hysteresis (thesis Chapters 2-3), ROS-free."""
