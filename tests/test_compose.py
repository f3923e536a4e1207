"""`--compose`: which processes hold which nodes, and how each is started."""

import pytest

from curla_trainer import launch
from curla_trainer.ros import composed


def _params(workers=1, compose=True, bag=False, remote=''):
    params = launch.load_yaml(launch.DEFAULT_PARAMS)
    launch.set_workers(params, workers)
    launch.set_compose(params, compose)
    launch.set_bag(params, '/tmp/curla-bag' if bag else None)
    if remote:
        launch.set_remote_workers(params, {int(k) for k in remote.split(',')})
    return params


def test_one_worker_composed_is_a_worker_and_a_learner_process_the_trainer_last():
    labels = [label for label, _ in launch.graph_processes(_params(bag=True))]
    assert labels == ['curla_recorder', 'curla_worker', 'curla_learner']
    assert launch.process_nodes('curla_worker') == ('curla_sim', 'curla_encoder')
    assert launch.process_nodes('curla_learner') == ('curla_agent', 'curla_trainer')
    assert launch.process_nodes('curla_sim.w1') == ('curla_sim',)
    # not composed: a process a node, as before
    labels = [label for label, _ in launch.graph_processes(_params(compose=False))]
    assert labels == [node for node, _ in launch.NODES]


def test_each_local_worker_is_one_process_under_its_namespace():
    labels = [label for label, _ in launch.graph_processes(_params(workers=3, remote='1'))]
    assert labels == ['curla_worker.w0', 'curla_worker.w2', 'curla_learner']
    assert launch.node_fqns('curla_worker.w2') == ['/w2/curla_sim', '/w2/curla_encoder']
    assert launch.node_fqns('curla_learner') == ['/curla_agent', '/curla_trainer']


def test_a_composed_process_gets_its_nodes_and_keeps_their_names():
    argv = launch.node_argv(launch.COMPOSED_MODULE, 'curla_worker', 'p.yaml', '/w1')
    i = argv.index(launch.COMPOSED_MODULE)
    assert argv[i + 1:i + 4] == ['curla_sim', 'curla_encoder', '--ros-args']
    assert '__node:=curla_worker' not in ' '.join(argv)  # each node keeps its own name
    assert argv[-2:] == ['-r', '__ns:=/w1']
    assert composed.parse_nodes(argv[i + 1:]) == ['curla_sim', 'curla_encoder']
    single = launch.node_argv('curla_sim.ros.sim_node', 'curla_sim', 'p.yaml')
    assert single[-2:] == ['-r', '__node:=curla_sim']


@pytest.mark.parametrize('argv, message', [
    (['--ros-args'], 'no node given'),
    (['curla_sim', 'curla_viewer', '--ros-args'], 'unknown node(s) curla_viewer'),
    (['curla_sim', 'curla_sim'], 'a node named twice'),
])
def test_a_composed_process_refuses_nodes_it_cannot_hold(argv, message):
    with pytest.raises(SystemExit, match=r'(?s)' + message.replace('(', r'\(')
                       .replace(')', r'\)') + '.*usage'):
        composed.parse_nodes(argv)


def test_the_cpu_plan_gives_the_worker_process_the_encoders_cpu():
    labels = [label for label, _ in launch.graph_processes(_params(bag=True))]
    assert launch.cpu_plan(labels, [0, 1]) == {
        'curla_worker': {1}, 'curla_recorder': {0}, 'curla_learner': {0}}
    labels = [label for label, _ in launch.graph_processes(_params(workers=2))]
    assert launch.cpu_plan(labels, [0, 1]) == {}  # two workers on 2 CPUs share them
    # on 4: each worker a CPU, the learner the third; the fourth stays shared
    assert launch.cpu_plan(labels, [0, 1, 2, 3]) == {
        'curla_worker.w0': {3}, 'curla_worker.w1': {2}, 'curla_learner': {1}}


def test_curla_train_refuses_compose_without_a_graph(tmp_path, capsys):
    from curla_trainer.cli import main

    code = main(['train', '--run', 'x', '--runs-dir', str(tmp_path), '--in-process',
                 '--compose'])
    assert code == 1 and '--in-process has no ROS graph' in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()


@pytest.mark.parametrize('hold, stall, refused', [(5.0, 10.0, False), (10.0, 10.0, True),
                                                  (3.0, 2.0, True)])
def test_a_hold_that_outlasts_the_stall_watchdog_is_refused(tmp_path, hold, stall, refused):
    from curla_trainer.errors import ConfigError

    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    base['curla_agent']['ros__parameters']['hold_timeout_s'] = hold
    base['curla_trainer']['ros__parameters']['stall_timeout_s'] = stall
    for workers, check in ((1, False), (2, refused)):
        if check:
            with pytest.raises(ConfigError, match='must be below the trainer'):
                launch.resolve(base, None, {'workers': workers}, tmp_path, None, False)
        else:
            launch.resolve(base, None, {'workers': workers}, tmp_path, None, False)
