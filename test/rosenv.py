"""Environment for tests that start ROS 2 processes: a private DDS domain, localhost only."""

import os


def ros_env():
    """Return a copy of os.environ with the run's ROS_DOMAIN_ID (set in conftest) on localhost."""
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(10 + os.getpid() % 90))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    return env
