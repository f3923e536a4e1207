"""Start the CuRLA graph with a full ROS 2 Jazzy install.

    ros2 launch curla_bringup curla.launch.py [params_file:=runs/NAME/params.yaml]


Reads the same parameters file as `curla train` (config/curla.yaml is that file). The
node names and executables match `curla_trainer.launch.NODES` and `RECORDER`, and the nodes
get the same CPU affinities as under `curla train` (through `taskset`; CURLA_PIN=0 turns it
off). The recorder records the bag in its `bag_dir` parameter; with none it exits at once.
"""

import os
import shutil

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = (
    ('curla_sim', 'sim_node'),
    ('curla_encoder', 'encoder_node'),
    ('curla_agent', 'agent_node'),
    ('curla_trainer', 'trainer_node'),
)
RECORDER = ('curla_recorder', 'recorder_node')


def _prefix(name: str) -> str | None:
    """`taskset -c CPUS` from curla_trainer.launch.cpu_plan, or None (no pinning)."""
    if os.environ.get('CURLA_PIN', '1') == '0' or shutil.which('taskset') is None:
        return None
    try:
        from curla_trainer.launch import cpu_plan
    except ImportError:
        return None
    cpus = cpu_plan([node for node, _ in (RECORDER, *NODES)]).get(name)
    return f'taskset -c {",".join(str(c) for c in sorted(cpus))}' if cpus else None


def generate_launch_description():
    """The recorder and the four nodes, each with the one parameters file."""
    default_params = os.path.join(
        get_package_share_directory('curla_bringup'), 'config', 'curla.yaml')
    params = LaunchConfiguration('params_file')
    nodes = [
        Node(package='curla_bringup', executable=executable, name=name, output='screen',
             parameters=[params], prefix=_prefix(name))
        for name, executable in (RECORDER, *NODES)
    ]
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameters of every node (curla.yaml)'),
        *nodes,
    ])
