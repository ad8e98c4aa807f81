"""ROS 2 nodes of afm_stage_sim: thin adapters over the ROS-free core."""
