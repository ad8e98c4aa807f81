"""Files: ROS parameter files read as rcl reads them, sample files, plots."""
