"""Packaging for the `parallel_platform` ament_python package.

Name, version, description, maintainer and license are read from package.xml,
so setup.py and package.xml can never drift apart.
"""

from glob import glob
import os
import xml.etree.ElementTree as ET

from setuptools import find_packages
from setuptools import setup

HERE = os.path.dirname(os.path.abspath(__file__))

_manifest = ET.parse(os.path.join(HERE, 'package.xml')).getroot()
package_name = _manifest.findtext('name').strip()
_maintainer = _manifest.find('maintainer')

# Console scripts, installed to lib/<package_name>/ so `ros2 run` finds them.
# One line per executable: 'name = module.path:function'.
CONSOLE_SCRIPTS = [
    'platform_experiments = platform_apps.experiments:main',
    'hinf_design = platform_apps.hinf_design:main',
    'platform_simulator_node = platform_nodes.platform_simulator_node:main',
    'motor_driver_node = platform_nodes.motor_driver_node:main',
    'dynamics_control_node = platform_nodes.dynamics_control_node:main',
    'acceleration_feedback_node = platform_nodes.acceleration_feedback_node:main',
    'driving_simulator_node = platform_nodes.driving_simulator_node:main',
    'rerun_logger_node = platform_nodes.rerun_logger_node:main',
    'loop_host = platform_nodes.loop_host:main',
    'platform_bringup = platform_graph.bringup:main',
]


def _files(pattern):
    """Return the files (not folders) matching a glob relative to setup.py."""
    return sorted(
        path for path in glob(pattern, root_dir=HERE)
        if os.path.isfile(os.path.join(HERE, path)))


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
    ('share/' + package_name + '/config', _files('config/*.yaml')),
]
for folder in sorted(path for path in glob('config/*/', root_dir=HERE)):
    data_files.append(('share/' + package_name + '/' + folder.rstrip('/'),
                       _files(folder + '*')))
if os.path.isdir(os.path.join(HERE, 'launch')):
    data_files.append(('share/' + package_name + '/launch', _files('launch/*')))

setup(
    name=package_name,
    version=_manifest.findtext('version').strip(),
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'bench.*']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer=_maintainer.text.strip(),
    maintainer_email=_maintainer.get('email'),
    description=' '.join(_manifest.findtext('description').split()),
    license=_manifest.findtext('license').strip(),
    tests_require=['pytest'],
    entry_points={
        'console_scripts': CONSOLE_SCRIPTS,
    },
)
