"""Environment for tests that start ROS 2 processes: a private DDS domain, localhost only."""

import os


def ros_env(domain_id=None):
    """Return a copy of os.environ isolated to a per-run ROS_DOMAIN_ID on localhost."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain_id if domain_id is not None else 100 + os.getpid() % 100)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env
