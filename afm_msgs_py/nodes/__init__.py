"""ROS 2 nodes of afm_msgs_py: the recorder and replay."""
