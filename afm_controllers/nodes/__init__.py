"""ROS 2 nodes of afm_controllers: controller, inverse_filter, reference (thin adapters)."""
