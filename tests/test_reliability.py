"""Runs that survive: private domains, stop signals, a dead launcher, a dead node."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from curla_sim.ros.procs import NodeProcess, stop_all
from curla_trainer import launch
from curla_trainer.errors import ConfigError


@pytest.mark.unit
def test_two_runs_at_once_get_different_domains(monkeypatch):
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    with launch.private_domain() as (a, explicit_a), launch.private_domain() as (b, _):
        assert not explicit_a
        assert a != b and 1 <= int(a) <= 100 and 1 <= int(b) <= 100
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    with launch.private_domain() as (c, explicit_c):
        assert (c, explicit_c) == ('42', True)


@pytest.mark.unit
def test_a_domain_with_curla_nodes_is_refused(monkeypatch):
    labels = [label for label, _ in launch.NODES]
    monkeypatch.setattr(launch, 'graph_nodes', lambda domain: ['/curla_sim', '/someone_else'])
    with pytest.raises(ConfigError, match='ROS domain 7 already has nodes named /curla_sim'):
        launch.check_graph_free('7', labels)
    monkeypatch.setattr(launch, 'graph_nodes', lambda domain: ['/someone_else'])
    launch.check_graph_free('7', labels)
    # A remote worker already up is not in the way of the run's own nodes, a second one is.
    monkeypatch.setattr(launch, 'graph_nodes', lambda domain: ['/w1/curla_sim'])
    launch.check_graph_free('7', ['curla_sim.w0', 'curla_encoder.w0', 'curla_agent'])
    with pytest.raises(ConfigError, match='nodes named /w1/curla_sim'):
        launch.check_graph_free('7', ['curla_sim.w1', 'curla_encoder.w1'])


@pytest.mark.unit
def test_restart_params_resume_and_continue_the_bag():
    params = {'curla_trainer': {'ros__parameters': {'bag_dir': 'bags/x', 'resume': False}},
              'curla_recorder': {'ros__parameters': {'bag_dir': 'bags/x'}},
              'curla_agent': {'ros__parameters': {'load_on_start': False}}}
    again = launch.restart_params(params)
    assert again['curla_trainer']['ros__parameters'] == {'bag_dir': 'bags/x', 'resume': True}
    assert again['curla_recorder']['ros__parameters'] == {'bag_dir': 'bags/x',
                                                          'bag_continue': True}
    assert again['curla_agent']['ros__parameters']['load_on_start'] is True
    assert params['curla_trainer']['ros__parameters']['resume'] is False  # a copy
    assert 'bag_continue' not in params['curla_recorder']['ros__parameters']


@pytest.mark.unit
def test_the_recorder_runs_only_with_a_bag_and_takes_the_trainers_recording_keys(tmp_path):
    # A params file from before the recorder was a node of its own (or a preset) sets the
    # recording keys in the trainer's section: they move to the recorder's.
    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    del base['curla_recorder']
    base['curla_trainer']['ros__parameters']['camera_every_train'] = 4
    with_bag = launch.resolve(base, None, {}, tmp_path / 'run', tmp_path / 'bag', False)
    trainer = with_bag['curla_trainer']['ros__parameters']
    recorder = with_bag['curla_recorder']['ros__parameters']
    assert 'camera_every_train' not in trainer and trainer['bag_dir'] == str(tmp_path / 'bag')
    assert recorder == {'camera_every_train': 4, 'bag_dir': str(tmp_path / 'bag'),
                        'bag_continue': False}
    assert launch.graph_processes(with_bag) == [launch.RECORDER, *launch.NODES]
    quick = launch.resolve(base, 'quick', {}, tmp_path / 'run', tmp_path / 'bag', False)
    assert quick['curla_recorder']['ros__parameters']['camera_every_train'] == 5
    no_bag = launch.resolve(base, None, {}, tmp_path / 'run', None, False)
    assert no_bag['curla_recorder']['ros__parameters']['bag_dir'] == ''
    assert launch.graph_processes(no_bag) == list(launch.NODES)


@pytest.mark.unit
def test_workers_get_a_sim_and_an_encoder_each_under_their_namespace(tmp_path):
    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    params = launch.resolve(base, None, {'workers': 2}, tmp_path / 'run', None, False)
    assert params['curla_agent']['ros__parameters']['workers'] == 2
    one = launch.resolve(base, None, {}, tmp_path / 'run', None, False)
    assert 'workers' not in one['curla_agent']['ros__parameters']   # one: the file as before
    assert launch.graph_params(one) == one
    assert launch.process_node('curla_sim.w1') == ('curla_sim', '/w1')
    assert launch.process_node('curla_agent') == ('curla_agent', '')
    argv = launch.node_argv('curla_sim.ros.sim_node', 'curla_sim', tmp_path / 'p.yaml', '/w1')
    assert argv[-4:] == ['-r', '__node:=curla_sim', '-r', '__ns:=/w1']
    nodes = launch.graph_params(params)
    assert nodes['/w1/curla_sim'] == nodes['/w0/curla_sim'] == params['curla_sim']
    assert nodes['/w1/curla_encoder'] == params['curla_encoder']
    # a resumed run's file has them already: they are redone from the plain sections
    nodes['curla_sim']['ros__parameters']['substeps'] = 7
    again = launch.graph_params(nodes)
    assert again['/w1/curla_sim']['ros__parameters']['substeps'] == 7


@pytest.mark.node
def test_a_namespaced_node_reads_its_section_of_the_params_file(tmp_path):
    import rclpy
    import yaml

    params = launch.resolve(launch.load_yaml(launch.DEFAULT_PARAMS), None, {'workers': 2},
                            tmp_path / 'run', None, False)
    params['curla_sim']['ros__parameters']['substeps'] = 3
    path = launch.write_params(launch.graph_params(params), tmp_path)
    assert '/w1/curla_sim' in yaml.safe_load(path.read_text())
    context = rclpy.Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', str(path),
                                      '-r', '__ns:=/w1'])
    try:
        node = rclpy.create_node('curla_sim', context=context,
                                 automatically_declare_parameters_from_overrides=True)
        assert node.get_fully_qualified_name() == '/w1/curla_sim'
        assert node.get_parameter('substeps').value == 3
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.unit
def test_a_new_bag_in_a_used_directory_is_refused_before_anything_starts(tmp_path):
    params = launch.resolve(launch.load_yaml(launch.DEFAULT_PARAMS), None, {},
                            tmp_path / 'run', tmp_path / 'bag', False)
    launch.check_bag_free(params)                      # missing: fine
    (tmp_path / 'bag').mkdir()
    launch.check_bag_free(params)                      # empty: fine
    (tmp_path / 'bag' / 'metadata.yaml').write_text('x')
    with pytest.raises(ConfigError, match='bag directory .* exists and is not empty'):
        launch.check_bag_free(params)
    launch.check_bag_free(launch.restart_params(params))   # a restart adds a file: fine


STUBBORN = textwrap.dedent("""
    import signal, time
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    print('ready', flush=True)
    time.sleep(60)
""")


@pytest.mark.unit
def test_stop_all_escalates_to_sigkill_for_every_node_at_once(tmp_path):
    procs = [NodeProcess(f'n{i}', [sys.executable, '-c', STUBBORN], str(tmp_path / f'{i}.log'))
             for i in range(3)]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(
            (tmp_path / f'{i}.log').read_text().strip() == 'ready' for i in range(3)):
        time.sleep(0.05)
    t0 = time.monotonic()
    codes = stop_all(procs, timeout=0.5)
    # SIGINT and SIGTERM ignored: killed after 2 x 0.5 s, together rather than one by one
    assert codes == {'n2': -signal.SIGKILL, 'n1': -signal.SIGKILL, 'n0': -signal.SIGKILL}
    assert time.monotonic() - t0 < 1.5 + 1.0


LAUNCHER = textwrap.dedent("""
    import sys, time
    from curla_sim.ros.procs import NodeProcess
    child = NodeProcess('child', [sys.executable, '-c',
        'from curla_sim.ros.common import exit_with_launcher; import time; '
        'exit_with_launcher(); print("up", flush=True); time.sleep(60)'], sys.argv[1])
    print(child.proc.pid, flush=True)
    time.sleep(60)
""")


@pytest.mark.unit
def test_a_node_exits_when_its_launcher_is_killed(tmp_path):
    log = tmp_path / 'child.log'
    launcher = subprocess.Popen([sys.executable, '-c', LAUNCHER, str(log)],
                                stdout=subprocess.PIPE, text=True)
    child_pid = int(launcher.stdout.readline())
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and 'up' not in (log.read_text() if log.exists() else ''):
        time.sleep(0.05)
    assert 'up' in log.read_text()
    launcher.kill()
    launcher.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and _alive(child_pid):
        time.sleep(0.05)
    assert not _alive(child_pid), 'the node outlived its SIGKILLed launcher'


def _alive(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().split()[2] != 'Z'
    except FileNotFoundError:
        return False


def _train(tmp_path, name, *extra):
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    argv = [sys.executable, '-m', 'curla_trainer.cli', 'train', '--run', name,
            '--runs-dir', str(tmp_path / 'runs'), '--bags-dir', str(tmp_path / 'bags'),
            '--eval-every', '0', *extra]
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


def _node_pids(run_dir) -> list[int]:
    out = subprocess.run(['pgrep', '-f', f'params-file {run_dir}/params.yaml'],
                         capture_output=True, text=True)
    return [int(p) for p in out.stdout.split()]


def _kill_node(run_dir, module: str, namespace: str = '') -> None:
    """SIGKILL the one process of node `module` (e.g. 'agent_node') in this run's graph,
    with a `namespace` the one of that worker ('/w1')."""
    pattern = f'{module} --ros-args --params-file {run_dir}/' + (
        f'.* -r __ns:={namespace}$' if namespace else '')
    pids = subprocess.run(['pgrep', '-f', pattern],
                          capture_output=True, text=True).stdout.split()
    assert len(pids) == 1, pids
    os.kill(int(pids[0]), signal.SIGKILL)


def _wait_for_episodes(run_dir, n: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    metrics = run_dir / 'metrics.csv'
    while time.monotonic() < deadline:
        if metrics.exists() and len(metrics.read_text().splitlines()) > n:
            return
        time.sleep(0.2)
    raise AssertionError(f'{metrics}: fewer than {n} episodes after {timeout} s')


def _kill_during_run(tmp_path, run: str, module: str, episodes: int, timeout: float,
                     *train_args, namespace: str = '') -> tuple[str, object]:
    """`curla train --run run`; SIGKILL node `module` (of worker `namespace`) after
    `episodes` episodes; the run must still end with exit 0. Returns (its output, its run
    directory)."""
    proc = _train(tmp_path, run, *train_args)
    run_dir = tmp_path / 'runs' / run
    try:
        _wait_for_episodes(run_dir, episodes, timeout=timeout)
        _kill_node(run_dir, module, namespace)
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, out
    return out, run_dir


@pytest.mark.graph
def test_sigterm_stops_the_graph_and_leaves_a_readable_bag(tmp_path):
    from curla_trainer.bag.analyze import analyze_bag

    proc = _train(tmp_path, 'term', '--total-steps', '5000', '--max-episode-steps', '40')
    run_dir = tmp_path / 'runs' / 'term'
    try:
        _wait_for_episodes(run_dir, 2, timeout=120)
        assert len(_node_pids(run_dir)) == 5   # the four nodes and the recorder
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=30)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert code == 128 + signal.SIGTERM
    assert elapsed < 15
    assert _node_pids(run_dir) == []
    # The recorder took what was queued and finalized the bag: a summary, no truncation.
    analyses, warnings = analyze_bag(tmp_path / 'bags' / 'term')
    assert warnings == []
    assert len([a for a in analyses if a.complete]) >= 2
    assert 'bag closed' in (run_dir / 'logs' / 'curla_recorder.log').read_text()


@pytest.mark.graph
def test_a_killed_recorder_is_restarted_and_the_run_goes_on(tmp_path):
    from curla_trainer.bag.analyze import analyze_bag, compare_records
    from curla_trainer.metrics import read_records

    # 25 episodes of 40 steps: on a fast machine a dozen run after the kill.
    out, run_dir = _kill_during_run(tmp_path, 'rec', 'recorder_node', 2, 120,
                                    '--total-steps', '1000', '--max-episode-steps', '40')
    assert 'recorder restart 1 of at most 3' in out
    restarts = json.loads((run_dir / 'restarts.json').read_text())
    assert [(r['node'], r['action']) for r in restarts] == [('curla_recorder', 'restarted')]
    records = read_records(run_dir / 'metrics.csv')
    assert [r.episode for r in records] == list(range(len(records)))
    assert records[-1].total_steps == 1000           # the lockstep nodes never stopped
    bag = tmp_path / 'bags' / 'rec'
    assert sorted(p.name for p in bag.glob('*.mcap')) == ['rec_0.mcap', 'rec_1.mcap']
    analyses, warnings = analyze_bag(bag)
    assert len(warnings) == 1 and 'rec_0.mcap' in warnings[0]   # killed: read to its chunk
    # The episodes published while no recorder ran (the one under way at the kill, and
    # what the dead recorder had not flushed) are missing; every one after them waited for
    # the new recorder and is whole, as the run's metrics have it.
    assert 'the new recorder joined after' in (run_dir / 'logs' / 'curla_trainer.log').read_text()
    whole = {a.record.episode: a.record for a in analyses if a.complete}
    missing = sorted(set(range(len(records))) - set(whole))
    assert missing and missing == list(range(missing[0], missing[-1] + 1)), missing
    assert missing[-1] < records[-1].episode
    for episode, record in whole.items():
        assert compare_records(record, records[episode]) == {}


class _DeadRecorder:
    """What RecorderRestarts.died reads of a recorder process that was SIGKILLed."""

    name = 'curla_recorder'
    proc = type('P', (), {'returncode': -9})()

    def __init__(self, tmp_path):
        self.log_path = str(tmp_path / 'curla_recorder.log')

    def last_lines(self):
        return ['Killed']


@pytest.mark.unit
def test_recorder_restarts_are_bounded_then_the_run_goes_on_without_a_bag(tmp_path, capsys):
    restarts = [{'node': 'curla_agent'}]
    policy = launch.RecorderRestarts(tmp_path, restarts, limit=2)
    assert [policy.died(_DeadRecorder(tmp_path)) for _ in range(3)] == [True, True, False]
    err = capsys.readouterr().err
    assert 'recorder restart 2 of at most 2' in err
    assert 'the run goes on WITHOUT recording its bag' in err
    written = json.loads((tmp_path / 'restarts.json').read_text())
    assert [r.get('action') for r in written] == [None, 'restarted', 'restarted',
                                                   'recording stopped']


def _restarted_once(out: str, run_dir, process: str, total_steps: int) -> list:
    """Check a run that lost `process` once: restarted from the checkpoint, its budget
    trained, every episode once; returns its records."""
    from curla_trainer.metrics import read_records

    assert 'restart 1 of at most 3' in out
    restarts = json.loads((run_dir / 'restarts.json').read_text())
    assert [r['node'] for r in restarts] == [process]
    records = read_records(run_dir / 'metrics.csv')
    assert [r.episode for r in records] == list(range(len(records)))  # none lost, none twice
    assert records[-1].total_steps == total_steps
    return records


@pytest.mark.graph
def test_a_killed_node_restarts_the_graph_from_the_checkpoint(tmp_path):
    from curla_trainer.bag.analyze import analyze_bag, compare_records

    # checkpoint_every is 10 episodes: kill the agent after the first checkpoint
    out, run_dir = _kill_during_run(tmp_path, 'rst', 'agent_node', 12, 180,
                                    '--total-steps', '900', '--max-episode-steps', '30')
    records = _restarted_once(out, run_dir, 'curla_agent', 900)
    assert len(list((tmp_path / 'bags' / 'rst').glob('*.mcap'))) == 2
    analyses, _ = analyze_bag(tmp_path / 'bags' / 'rst')
    by_episode = {a.record.episode: a.record for a in analyses if a.complete}
    assert sorted(by_episode) == [r.episode for r in records]
    for record in records:
        assert compare_records(by_episode[record.episode], record) == {}, record.episode


@pytest.mark.graph
def test_a_killed_composed_process_restarts_the_graph_from_the_checkpoint(tmp_path):
    # `--compose`: the learner process (the agent and the trainer) SIGKILLed after the first
    # checkpoint is a dead node as any other: the graph starts again from the checkpoint.

    out, run_dir = _kill_during_run(tmp_path, 'cmp', 'curla_trainer', 12, 180, '--compose',
                                    '--total-steps', '900', '--max-episode-steps', '30',
                                    '--no-bag')
    _restarted_once(out, run_dir, 'curla_learner', 900)


class _Payload:
    """A pickled object whose loading would run code (its class is looked up and called)."""

    def __reduce__(self):
        return (os.system, ('echo pwned > /dev/null',))


@pytest.mark.unit
def test_checkpoints_refuse_pickles_that_would_run_code(tmp_path):
    import torch

    from curla_agent.errors import CheckpointError
    from curla_agent.online import read_policy
    from curla_agent.vae.weights_io import WeightsError, read

    path = tmp_path / 'evil.pt'
    torch.save({'format': 'curla_agent.ppo/1', 'model': _Payload()}, path)
    with pytest.raises(CheckpointError, match=str(path)):
        read_policy(path)
    with pytest.raises(WeightsError, match=f'cannot read weights file {path}'):
        read(path)
    path.write_bytes(path.read_bytes()[:40])  # truncated
    with pytest.raises(WeightsError, match=f'cannot read weights file {path}'):
        read(path)


@pytest.mark.unit
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_ends_an_in_process_run_and_keeps_its_checkpoint(tmp_path, sig):
    proc = _train(tmp_path, 'inproc', '--in-process', '--total-steps', '100000',
                  '--max-episode-steps', '30')
    run_dir = tmp_path / 'runs' / 'inproc'
    try:
        _wait_for_episodes(run_dir, 11, timeout=120)  # a checkpoint every 10 episodes
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + sig, out
    assert f'{signal.Signals(sig).name}; the last checkpoint stays' in out
    assert (run_dir / 'checkpoints' / 'agent.pt').is_file()
    assert json.loads((run_dir / 'trainer_state.json').read_text())['state']['train_done'] >= 10


@pytest.mark.unit
def test_a_domain_set_by_hand_is_not_handed_to_a_coordinated_run(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '1')
    with launch.private_domain() as (mine, _):
        monkeypatch.delenv('ROS_DOMAIN_ID')
        with launch.private_domain() as (other, explicit):
            assert not explicit and other != mine == '1'


@pytest.mark.unit
def test_the_trainer_reads_recorder_restarts_and_tells_a_new_recorder(tmp_path):
    from curla_trainer.launch import RecorderRestarts, recorder_restarts
    from curla_trainer.ros.trainer_node import new_reader_on_each

    assert recorder_restarts(tmp_path) == 0   # no file yet

    restarts = [{'node': 'curla_agent', 'action': 'restarted'}]  # a graph restart
    watcher = RecorderRestarts(tmp_path, restarts, limit=1)
    watcher.died(_DeadRecorder(tmp_path))
    assert recorder_restarts(tmp_path) == 1
    watcher.died(_DeadRecorder(tmp_path))     # past the limit: recording stopped
    assert recorder_restarts(tmp_path) == 1
    # The dead recorder's readers linger: only a GID that was not there counts.
    before = {'/odom': frozenset({b'old'}), '/image': frozenset({b'enc', b'old'})}
    assert not new_reader_on_each(before, before)
    assert not new_reader_on_each(before, {'/odom': frozenset({b'old', b'new'}),
                                           '/image': frozenset({b'enc', b'old'})})
    assert not new_reader_on_each(before, {'/odom': frozenset({b'new'})})
    assert new_reader_on_each(before, {'/odom': frozenset({b'new'}),
                                       '/image': frozenset({b'enc', b'new'})})


@pytest.mark.graph
def test_a_killed_worker_sim_restarts_the_two_worker_graph_from_the_checkpoint(tmp_path):
    from curla_trainer.bag.analyze import analyze_bag, compare_records
    from curla_trainer.metrics import read_records

    # A local worker's node is the launcher's: its death restarts the whole graph from the
    # checkpoint (every 10 episodes, counted over both workers), as one worker's would.
    out, run_dir = _kill_during_run(tmp_path, 'w2', 'sim_node', 12, 180, '--workers', '2',
                                    '--total-steps', '900', '--max-episode-steps', '30',
                                    namespace='/w1')
    assert 'restart 1 of at most 3' in out
    restarts = json.loads((run_dir / 'restarts.json').read_text())
    assert [r['node'] for r in restarts] == ['curla_sim.w1']
    records = read_records(run_dir / 'metrics.csv')
    # rows in the order the workers finished them: none lost, none twice
    assert sorted(r.episode for r in records) == list(range(len(records)))
    assert max(r.total_steps for r in records) == 900
    after = [r for r in records if r.episode >= 10]      # redone after the checkpoint
    assert {r.worker for r in after} == {0, 1}           # both workers came back
    analyses, _ = analyze_bag(tmp_path / 'bags' / 'w2')
    by_key = {(a.record.worker, a.record.episode): a.record for a in analyses if a.complete}
    for record in records:
        assert compare_records(by_key[(record.worker, record.episode)], record) == {}, record


@pytest.mark.unit
def test_stop_signals_take_sigint_even_where_it_was_inherited_ignored():
    # A process started in a shell's background inherits SIGINT ignored, and Python then
    # installs no handler: `curla worker` ignored a test's SIGINT that way.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with pytest.raises(KeyboardInterrupt), launch.stop_signals():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(2)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN      # restored after
        with pytest.raises(launch.Stop), launch.stop_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(2)
    finally:
        signal.signal(signal.SIGINT, previous)
