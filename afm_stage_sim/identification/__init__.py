"""Identification of the hysteresis model from data (thesis Section 3.3, Chapter 4), ROS-free."""
