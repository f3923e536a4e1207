"""ament_python package: thin executables over the curla-ros Python packages."""

from glob import glob

from setuptools import setup

PACKAGE = 'curla_bringup'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=[PACKAGE],
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    description='Launch file and parameters of the CuRLA-ROS graph.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = curla_sim.ros.sim_node:main',
            'encoder_node = curla_agent.ros.encoder_node:main',
            'agent_node = curla_agent.ros.agent_node:main',
            'trainer_node = curla_trainer.ros.trainer_node:main',
            'recorder_node = curla_trainer.ros.recorder_node:main',
        ],
    },
)
