"""Keep hand-started test runs (plain `pytest`) as isolated as `make test`."""

import os

# No DDS traffic may leave loopback during tests.
if os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE') != 'LOCALHOST':
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('ROS_DOMAIN_ID', '77')
os.environ.pop('ROS_STATIC_PEERS', None)  # static peers would bypass LOCALHOST
os.environ['MPLBACKEND'] = 'Agg'
