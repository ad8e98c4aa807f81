"""Console scripts of afm_msgs_py: ``afm-bag``."""
