"""ament_python package `backlash_control` (builds with colcon, installs with pip)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'backlash_control'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=[PACKAGE, PACKAGE + '.*', 'plant_node']),
    package_data={PACKAGE + '.ros': ['fastdds_localhost.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/launch', glob('launch/*.launch.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='backlash_control maintainers',
    maintainer_email='maintainers@users.noreply.example',
    description='Odai-Hori gear torque compensation testbench for a two-inertia system with '
    'backlash',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'backlash-testbench = backlash_control.cli:main',
            'plant_node = plant_node.node:main',
            'gear_torque_observer = backlash_control.ros.observer_node:main',
            'speed_controller = backlash_control.ros.controller_node:main',
            'gear_torque_compensator = backlash_control.ros.compensator_node:main',
            'testbench_container = backlash_control.ros.container:main',
        ],
        # python-can finds the two-process bus by its interface name
        'can.interface': ['backlash_udp = plant_node.udp_can:UdpLoopbackBus'],
    },
)
