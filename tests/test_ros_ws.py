"""ros_ws's bringup package and `curla train` cannot drift apart."""

import ast
import re
from pathlib import Path

import pytest

from curla_trainer.launch import DEFAULT_PARAMS, NODES, RECORDER

pytestmark = pytest.mark.unit

PKG = Path(__file__).resolve().parents[1] / 'ros_ws' / 'src' / 'curla_bringup'


def test_launch_file_reads_the_same_yaml():
    shipped = PKG / 'config' / 'curla.yaml'
    assert shipped.is_symlink() and shipped.resolve() == DEFAULT_PARAMS.resolve()


def test_launch_nodes_match_the_cli_launcher():
    tree = ast.parse((PKG / 'launch' / 'curla.launch.py').read_text())
    nodes = next(n for n in tree.body if isinstance(n, ast.Assign)
                 and n.targets[0].id == 'NODES')
    launch_nodes = ast.literal_eval(nodes.value)
    setup = (PKG / 'setup.py').read_text()
    scripts = dict(re.findall(r"'(\w+) = ([\w.]+):main'", setup))
    assert [name for name, _ in launch_nodes] == [name for name, _ in NODES]
    for (name, executable), (_, module) in zip(launch_nodes, NODES, strict=True):
        assert scripts[executable] == module, name
    recorder = next(n for n in tree.body if isinstance(n, ast.Assign)
                    and n.targets[0].id == 'RECORDER')
    name, executable = ast.literal_eval(recorder.value)
    assert (name, scripts[executable]) == RECORDER


def test_yaml_has_a_section_per_node_and_nothing_else():
    import yaml

    params = yaml.safe_load(DEFAULT_PARAMS.read_text())
    assert set(params) == {name for name, _ in (RECORDER, *NODES)}
    assert all(set(section) == {'ros__parameters'} for section in params.values())


def test_cpu_plan_gives_the_encoder_its_own_cpu_on_two():
    from curla_trainer.launch import cpu_plan

    names = [node for node, _ in NODES]
    plan = cpu_plan(names, cpus=[0, 1])
    assert plan['curla_encoder'] == {1}
    assert all(plan[n] == {0} for n in names if n != 'curla_encoder')


def test_cpu_plan_keeps_the_recorder_off_the_encoders_cpu():
    from curla_trainer.launch import cpu_plan

    names = [node for node, _ in (RECORDER, *NODES)]
    two = cpu_plan(names, cpus=[0, 1])
    assert two['curla_encoder'] == {1} and two['curla_recorder'] == {0}
    four = cpu_plan(names, cpus=range(4))
    assert four['curla_recorder'] == four['curla_trainer'] == {0}


def test_cpu_plan_dedicates_in_order_and_keeps_one_cpu_shared():
    from curla_trainer.launch import cpu_plan

    names = [node for node, _ in NODES]
    three = cpu_plan(names, cpus=[4, 5, 6])
    assert three['curla_encoder'] == {6} and three['curla_sim'] == {5}
    assert three['curla_agent'] == three['curla_trainer'] == {4}
    eight = cpu_plan(names, cpus=range(8))
    assert eight['curla_encoder'] == {7} and eight['curla_sim'] == {6}
    assert eight['curla_agent'] == {5}
    assert eight['curla_trainer'] == set(range(5))   # the unpinned rest share the others
    assert cpu_plan(names, cpus=[0]) == {}          # one CPU: nothing to separate


def test_cpu_plan_for_workers_dedicates_whole_tiers_or_lets_everything_share():
    from curla_trainer.launch import cpu_plan, graph_processes, load_yaml, resolve

    params = resolve(load_yaml(DEFAULT_PARAMS), None, {'workers': 2}, Path('/tmp/run'),
                     None, False)
    names = [label for label, _ in graph_processes(params)]
    assert names == ['curla_sim.w0', 'curla_encoder.w0', 'curla_sim.w1', 'curla_encoder.w1',
                     'curla_agent', 'curla_trainer']
    assert cpu_plan(names, cpus=[0, 1]) == {}            # 2 encoders, 1 CPU to give: share
    three = cpu_plan(names, cpus=[0, 1, 2])
    assert three['curla_encoder.w0'] == {2} and three['curla_encoder.w1'] == {1}
    assert all(three[n] == {0} for n in names if 'encoder' not in n)
    four = cpu_plan(names, cpus=range(4))                # the sims do not fit: they share
    assert four['curla_sim.w0'] == four['curla_sim.w1'] == four['curla_agent'] == {0, 1}
    five = cpu_plan(names, cpus=range(5))
    assert five['curla_sim.w0'] | five['curla_sim.w1'] == {1, 2}
    assert five['curla_agent'] == five['curla_trainer'] == {0}  # the agent would leave none
    six = cpu_plan(names, cpus=range(6))
    assert six['curla_agent'] == {1} and six['curla_trainer'] == {0}


def test_node_process_applies_its_cpus():
    import os
    import sys

    from curla_sim.ros.procs import NodeProcess

    cpus = sorted(os.sched_getaffinity(0))[:1]
    proc = NodeProcess('probe', [sys.executable, '-c', 'import os, time; time.sleep(5)'],
                       cpus=cpus)
    try:
        assert os.sched_getaffinity(proc.proc.pid) == set(cpus)
    finally:
        proc.stop()


def _launch_file(monkeypatch):
    """The launch file, loaded with stand-ins for the launch packages (not on PyPI)."""
    import importlib.util
    import shutil
    import sys
    import types

    stubs = {'ament_index_python': {}, 'ament_index_python.packages':
             {'get_package_share_directory': lambda pkg: '/nowhere'},
             'launch': {'LaunchDescription': object}, 'launch.actions':
             {'DeclareLaunchArgument': object, 'OpaqueFunction': object},
             'launch.substitutions': {'LaunchConfiguration': object}, 'launch_ros': {},
             'launch_ros.actions': {'Node': object}}
    for name, attrs in stubs.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr(shutil, 'which', lambda cmd: '/usr/bin/' + cmd)
    spec = importlib.util.spec_from_file_location('curla_launch', PKG / 'launch' /
                                                  'curla.launch.py')
    launch_file = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(launch_file)
    return launch_file


def test_launch_file_pins_like_the_cli(monkeypatch):
    # Each node's taskset prefix against cpu_plan, and CURLA_PIN=0 turns it off.
    from curla_trainer.launch import cpu_plan

    launch_file = _launch_file(monkeypatch)
    plan = cpu_plan([name for name, _ in (RECORDER, *NODES)])
    for name, _ in (RECORDER, *NODES):
        want = f'taskset -c {",".join(str(c) for c in sorted(plan[name]))}' if plan else None
        assert launch_file._prefix(name) == want, name
    monkeypatch.setenv('CURLA_PIN', '0')
    assert all(launch_file._prefix(name) is None for name, _ in NODES)


def test_launch_file_with_workers_starts_the_graph_of_curla_train_workers(monkeypatch,
                                                                         tmp_path):
    # workers:=2 gives the processes curla train --workers 2 runs, each worker's nodes in
    # its namespace, all reading one file with the namespaced sections and workers: 2.
    import yaml

    from curla_trainer.launch import cpu_plan, graph_processes, load_yaml, set_workers

    launch_file = _launch_file(monkeypatch)
    nodes = launch_file.worker_nodes(str(DEFAULT_PARAMS), 2, str(tmp_path))
    want = load_yaml(DEFAULT_PARAMS)
    set_workers(want, 2)
    labels = [label for label, _ in graph_processes(want)]
    assert [(n['name'], n['namespace'], n['executable']) for n in nodes] == [
        ('curla_sim', '/w0', 'sim_node'), ('curla_encoder', '/w0', 'encoder_node'),
        ('curla_sim', '/w1', 'sim_node'), ('curla_encoder', '/w1', 'encoder_node'),
        ('curla_agent', '', 'agent_node'), ('curla_trainer', '', 'trainer_node')]
    assert len(labels) == len(nodes)           # no bag_dir in the shipped file: no recorder
    plan = cpu_plan(labels)
    for node, label in zip(nodes, labels, strict=True):
        cpus = plan.get(label)
        assert node['prefix'] == (f'taskset -c {",".join(map(str, sorted(cpus)))}'
                                  if cpus else None), label
    written = yaml.safe_load((tmp_path / 'params.yaml').read_text())
    assert {n['params_file'] for n in nodes} == {str(tmp_path / 'params.yaml')}
    assert written['/w1/curla_sim'] == written['curla_sim']
    assert written['curla_trainer']['ros__parameters']['workers'] == 2
    assert written['curla_agent']['ros__parameters']['workers'] == 2


def test_launch_file_starts_a_process_a_node_even_for_a_composed_run(monkeypatch, tmp_path):
    # A run's params.yaml from `curla train --compose` has compose: true; ros2 launch has no
    # composed executable, so it starts the nodes one by one all the same.
    import yaml

    from curla_trainer.launch import load_yaml, set_compose

    params = load_yaml(DEFAULT_PARAMS)
    set_compose(params, True)
    (tmp_path / 'in.yaml').write_text(yaml.safe_dump(params))
    nodes = _launch_file(monkeypatch).worker_nodes(str(tmp_path / 'in.yaml'), 2,
                                                   str(tmp_path / 'out'))
    assert [n['executable'] for n in nodes] == [
        'sim_node', 'encoder_node', 'sim_node', 'encoder_node', 'agent_node', 'trainer_node']
