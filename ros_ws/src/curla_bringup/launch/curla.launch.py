"""Start the CuRLA graph with a full ROS 2 Jazzy install.

    ros2 launch curla_bringup curla.launch.py [params_file:=runs/NAME/params.yaml] [workers:=N]


Reads the same parameters file as `curla train` (config/curla.yaml is that file). The
node names and executables match `curla_trainer.launch.NODES` and `RECORDER`, and the nodes
get the same CPU affinities as under `curla train` (through `taskset`; CURLA_PIN=0 turns it
off). The recorder records the bag in its `bag_dir` parameter; with none it exits at once.

With `workers:=N` (N > 1) the graph is `curla train --workers N`'s: every worker's sim and
encoder under /w<k>, the agent, trainer and recorder told N. The nodes then read a copy of
the parameters file with each worker's sections under its nodes' full names (/w1/curla_sim:
what a node in a namespace matches), written by `curla_trainer.launch.graph_params` into a
temporary directory, the processes and their CPUs being `graph_processes` and `cpu_plan`'s.
"""

import os
import shutil
import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = (
    ('curla_sim', 'sim_node'),
    ('curla_encoder', 'encoder_node'),
    ('curla_agent', 'agent_node'),
    ('curla_trainer', 'trainer_node'),
)
RECORDER = ('curla_recorder', 'recorder_node')


def _prefix(name: str, labels=None) -> str | None:
    """`taskset -c CPUS` from curla_trainer.launch.cpu_plan, or None (no pinning).

    `labels`: every process of the graph (default: the one-worker graph's nodes).
    """
    if os.environ.get('CURLA_PIN', '1') == '0' or shutil.which('taskset') is None:
        return None
    try:
        from curla_trainer.launch import cpu_plan
    except ImportError:
        return None
    labels = labels or [node for node, _ in (RECORDER, *NODES)]
    cpus = cpu_plan(labels).get(name)
    return f'taskset -c {",".join(str(c) for c in sorted(cpus))}' if cpus else None


def worker_nodes(params_file: str, workers: int, out_dir: str) -> list[dict]:
    """Every node of a graph of `workers` rollout workers, as `curla train --workers` runs it.

    Each as name, executable, namespace, parameters file and taskset prefix. The
    parameters are `params_file`'s with `workers` set and each worker's sections
    namespaced, written to out_dir/params.yaml.
    """
    from curla_trainer.launch import (
        graph_params,
        graph_processes,
        load_yaml,
        process_node,
        set_compose,
        set_workers,
        write_params,
    )

    params = load_yaml(params_file)
    set_workers(params, workers)
    set_compose(params, False)  # a Node action a node: `compose` is curla train's
    written = str(write_params(graph_params(params), Path(out_dir)))
    processes = graph_processes(params)
    labels = [label for label, _ in processes]
    nodes = []
    for label, module in processes:
        name, namespace = process_node(label)
        nodes.append({'name': name, 'executable': module.rsplit('.', 1)[1],
                      'namespace': namespace, 'params_file': written,
                      'prefix': _prefix(label, labels)})
    return nodes


def _worker_graph(context):
    workers = int(LaunchConfiguration('workers').perform(context))
    params_file = LaunchConfiguration('params_file').perform(context)
    if workers <= 1:
        return [Node(package='curla_bringup', executable=executable, name=name,
                     output='screen', parameters=[params_file], prefix=_prefix(name))
                for name, executable in (RECORDER, *NODES)]
    out_dir = tempfile.mkdtemp(prefix='curla_launch_')
    return [Node(package='curla_bringup', executable=n['executable'], name=n['name'],
                 namespace=n['namespace'] or None, output='screen',
                 parameters=[n['params_file']], prefix=n['prefix'])
            for n in worker_nodes(params_file, workers, out_dir)]


def generate_launch_description():
    """The recorder and the four nodes (every worker's sim and encoder with workers:=N)."""
    default_params = os.path.join(
        get_package_share_directory('curla_bringup'), 'config', 'curla.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='parameters of every node (curla.yaml)'),
        DeclareLaunchArgument('workers', default_value='1',
                              description="rollout workers (curla train's --workers)"),
        OpaqueFunction(function=_worker_graph),
    ])
