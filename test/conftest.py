"""Keep hand-started test runs (plain `pytest`) as isolated as `make test`."""

import os

import pytest

# No DDS traffic may leave loopback during tests.
if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', '77')
os.environ.pop('ROS_STATIC_PEERS', None)  # static peers would bypass LOCALHOST
os.environ['MPLBACKEND'] = 'Agg'


@pytest.fixture(scope='module')
def platform():
    """The platform of ``config/platform.yaml``, loaded once per test module."""
    from parallel_platform.model import load_default_platform
    return load_default_platform()
