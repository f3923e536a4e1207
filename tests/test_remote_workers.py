"""Workers that join from another host: `curla worker` and `curla train --remote-workers`.

The graph tests start the remote worker as another host would, in processes of its own
with only the run's domain in common (ROS_DOMAIN_ID), here on the loopback.
"""

import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time

import pytest
import yaml

from curla_trainer import cli, launch
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import read_records


def _resolved(tmp_path, workers=3, remote=(1,)):
    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    params = launch.resolve(base, None, {'workers': workers, 'track': 'oval'},
                            tmp_path / 'run', None, False)
    launch.set_remote_workers(params, remote)
    return params


@pytest.mark.unit
def test_the_launcher_starts_no_process_of_a_remote_worker(tmp_path):
    params = _resolved(tmp_path, workers=3, remote=(1,))
    assert params['curla_trainer']['ros__parameters']['remote_workers'] == '1'
    labels = [label for label, _ in launch.graph_processes(params)]
    assert labels == ['curla_sim.w0', 'curla_encoder.w0', 'curla_sim.w2', 'curla_encoder.w2',
                      'curla_agent', 'curla_trainer']
    # ... but the nodes still read the remote worker's sections (a params file is one file)
    assert '/w1/curla_sim' in launch.graph_params(params)


@pytest.mark.unit
@pytest.mark.parametrize('workers, remote, match', [
    (3, (0,), r'remote workers \[0\] out of range: give workers 1 to 2 \(worker 0 runs the '
              'evaluations'),
    (3, (3,), r'remote workers \[3\] out of range'),
    (1, (1,), r'need --workers 2 or more \(this run has 1\)'),
])
def test_remote_workers_are_1_to_n_minus_1(tmp_path, workers, remote, match):
    with pytest.raises(ConfigError, match=match):
        _resolved(tmp_path, workers=workers, remote=remote)


@pytest.mark.unit
def test_a_remote_workers_file_holds_its_own_sections_from_a_run_or_the_shipped_file(tmp_path):
    params = _resolved(tmp_path)
    graph = launch.graph_params(params)
    own = launch.worker_params(graph, '/w1')
    assert list(own) == ['/w1/curla_sim', '/w1/curla_encoder']
    assert own['/w1/curla_sim'] == graph['/w1/curla_sim']
    assert own['/w1/curla_sim']['ros__parameters']['track'] == 'oval'
    # Again from its own file (idempotent), and from the shipped file: the trainer's track.
    assert launch.worker_params(own, '/w1') == own
    shipped = launch.worker_params(launch.load_yaml(launch.DEFAULT_PARAMS), '/w2')
    assert shipped['/w2/curla_sim']['ros__parameters']['track'] == 'highway'
    assert shipped['/w2/curla_encoder']['ros__parameters']['weights'] == ''   # the shipped
    assert launch.worker_file(tmp_path / 'run', '/w1') == tmp_path / 'run' / 'worker_w1.yaml'


@pytest.mark.unit
def test_the_printed_command_carries_the_runs_domain_and_discovery(monkeypatch, tmp_path):
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    monkeypatch.delenv('ROS_STATIC_PEERS', raising=False)
    assert launch.worker_command('/w1', tmp_path / 'a b' / 'worker_w1.yaml', '63') == (
        f"ROS_DOMAIN_ID=63 ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET curla worker --namespace /w1 "
        f"--params '{tmp_path}/a b/worker_w1.yaml'")
    monkeypatch.setenv('ROS_STATIC_PEERS', '192.168.1.7')
    assert 'ROS_STATIC_PEERS=192.168.1.7 curla worker' in launch.worker_command(
        '/w1', tmp_path / 'w.yaml', '63')
    params = _resolved(tmp_path)
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE')
    monkeypatch.delenv('ROS_STATIC_PEERS')
    launch.announce_remote_workers(params, tmp_path / 'run', '63')
    written = yaml.safe_load((tmp_path / 'run' / 'worker_w1.yaml').read_text())
    assert written == launch.worker_params(launch.graph_params(params), '/w1')


@pytest.mark.unit
@pytest.mark.parametrize('text, match', [
    ('w1x', r"--namespace 'w1x': give a worker namespace /w<k>"),
    ('/robot', 'give a worker namespace'),
    ('/w0', 'worker 0 runs the evaluations and starts with `curla train`'),
])
def test_a_worker_namespace_is_w_k_with_k_from_1(text, match):
    with pytest.raises(ConfigError, match=match):
        launch.worker_namespace_of(text)
    assert launch.worker_namespace_of('/w3') == launch.worker_namespace_of('w3') == '/w3'


@pytest.mark.unit
@pytest.mark.parametrize('argv, message', [
    (['worker', '--namespace', '/x1'], "--namespace '/x1': give a worker namespace"),
    (['worker', '--namespace', '/w1', '--params', 'missing.yaml'], 'missing.yaml: no such file'),
    (['train', '--workers', '2', '--remote-workers', '0'], 'remote workers [0] out of range'),
    (['train', '--workers', '2', '--remote-workers', 'one'],
     "--remote-workers must be comma-separated worker numbers, got 'one'"),
    (['train', '--workers', '2', '--remote-workers', '1', '--in-process'],
     '--in-process has no ROS graph'),
])
def test_bad_input_is_one_clear_line(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 1
    assert message in capsys.readouterr().err


@pytest.mark.unit
def test_a_worker_needs_the_runs_domain_and_a_run_of_that_many_workers(tmp_path, monkeypatch):
    params = launch.graph_params(_resolved(tmp_path, workers=2))
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    with pytest.raises(ConfigError, match="set ROS_DOMAIN_ID to the run's domain"):
        launch.run_worker('/w1', params, tmp_path / 'w')
    monkeypatch.setenv('ROS_DOMAIN_ID', '64')
    with pytest.raises(ConfigError, match=r'a run of 2 workers \(/w1 to /w1\)'):
        launch.run_worker('/w2', params, tmp_path / 'w')
    params['/w1/curla_encoder']['ros__parameters']['weights'] = str(tmp_path / 'none.onnx')
    with pytest.raises(ConfigError, match='none.onnx: no such file on this host'):
        launch.run_worker('/w1', params, tmp_path / 'w')
    assert not (tmp_path / 'w').exists()   # nothing started


# --- over the graph, on the loopback ------------------------------------------------------


class _Lines:
    """A process's output lines, read by a thread while it runs."""

    def __init__(self, proc):
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._thread.start()

    def _read(self, proc):
        for line in proc.stdout:
            self.lines.append(line.rstrip('\n'))

    def wait_for(self, pattern: str, timeout: float) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                match = re.search(pattern, line)
                if match:
                    return match
            time.sleep(0.2)
        raise AssertionError(f'no line matching {pattern!r} in {timeout} s:\n' + self.text)

    @property
    def text(self) -> str:
        self._thread.join(timeout=0.1)
        return '\n'.join(self.lines)


def _popen(argv, env, cwd, shell=False):
    return subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            shell=shell)


def _remote_run(tmp_path, domain: int, total_steps: int, stall_s: float):
    """`curla train --workers 2 --remote-workers 1` and the worker its printed command starts.

    Returns (train process, its lines, worker process, its lines, run dir). The worker is
    started from the printed command only, in a session of its own, with the domain it
    names: what a remote host has.
    """
    params = launch.load_yaml(launch.DEFAULT_PARAMS)
    params['curla_trainer']['ros__parameters']['stall_timeout_s'] = stall_s
    # The agent gives up on a silent worker before the trainer's watchdog would end the
    # episode of the worker it holds (`launch.check_timeouts`).
    params['curla_agent']['ros__parameters']['hold_timeout_s'] = stall_s / 2
    (tmp_path / 'params.yaml').write_text(yaml.safe_dump(params))
    env = {**os.environ, 'ROS_DOMAIN_ID': str(domain),
           'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    train = _popen([sys.executable, '-m', 'curla_trainer.cli', 'train', '--run', 'r',
                    '--params', 'params.yaml', '--workers', '2', '--remote-workers', '1',
                    '--total-steps', str(total_steps), '--max-episode-steps', '40',
                    '--eval-every', '0', '--no-bag', '--no-pin'], env, tmp_path)
    train_out = _Lines(train)
    command = train_out.wait_for(r'^  (ROS_DOMAIN_ID=\S+ .*curla worker .*)$', 60).group(1)
    # The trainer waits for it and says so before the first episode.
    train_out.wait_for(r'waiting for remote worker /w1', 30)
    assert f'ROS_DOMAIN_ID={domain} ' in command
    words = shlex.split(command)
    assignments = dict(word.split('=', 1) for word in words if re.match(r'^[A-Z_]+=', word))
    argv = words[words.index('curla') + 1:]
    # Another host's environment: ours without the run's domain, then what the command sets.
    host_env = {k: v for k, v in os.environ.items()
                if k not in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')}
    worker = _popen([sys.executable, '-m', 'curla_trainer.cli', *argv, '--out',
                     str(tmp_path / 'host'), '--no-pin'], {**host_env, **assignments}, tmp_path)
    return train, train_out, worker, _Lines(worker), tmp_path / 'runs' / 'r'


def _stop(*procs):
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _worker_nodes(tmp_path) -> list[int]:
    """The pids of the worker's nodes (they read the params file in its --out dir)."""
    out = subprocess.run(['pgrep', '-f', f'params-file {tmp_path / "host"}/params.yaml'],
                         capture_output=True, text=True)
    return [int(pid) for pid in out.stdout.split()]


@pytest.mark.graph
def test_a_remote_worker_started_by_its_command_joins_and_the_run_trains_both(tmp_path):
    domain = 60 + os.getpid() % 5
    train, train_out, worker, worker_out, run_dir = _remote_run(tmp_path, domain, 400, 10.0)
    try:
        code = train.wait(timeout=120)
        assert code == 0, train_out.text
        nodes = _worker_nodes(tmp_path)
        assert len(nodes) == 2, nodes               # the run's end does not stop the worker
        worker.send_signal(signal.SIGINT)           # its host stops it: both nodes go
        assert worker.wait(timeout=30) == 128 + signal.SIGINT, worker_out.text
    finally:
        _stop(train, worker)
    assert _worker_nodes(tmp_path) == []
    assert 'curla worker: /w1 on ROS domain' in worker_out.text
    records = read_records(run_dir / 'metrics.csv')
    assert {r.worker for r in records} == {0, 1}
    assert sorted(r.episode for r in records) == list(range(len(records)))
    assert sum(r.steps for r in records) == 400 and max(r.total_steps for r in records) == 400
    assert all(r.termination.value != 'aborted' for r in records)
    logs = {p.name for p in (run_dir / 'logs').iterdir()}
    assert 'curla_sim.w1.log' not in logs and 'curla_sim.w0.log' in logs   # not started here
    assert (tmp_path / 'host' / 'curla_sim.w1.log').exists()


@pytest.mark.graph
def test_a_remote_worker_killed_mid_run_is_lost_and_the_run_finishes_on_worker_0(tmp_path):
    domain = 65 + os.getpid() % 5
    train, train_out, worker, worker_out, run_dir = _remote_run(tmp_path, domain, 800, 3.0)
    try:
        train_out.wait_for(r'episode +\d+ \[train w1\]', 90)
        nodes = _worker_nodes(tmp_path)
        assert len(nodes) == 2, nodes
        for pid in nodes + [worker.pid]:            # the host is gone: nothing says goodbye
            os.kill(pid, signal.SIGKILL)
        killed_at = len(read_records(run_dir / 'metrics.csv'))
        code = train.wait(timeout=120)
        assert code == 0, train_out.text
    finally:
        _stop(train, worker)
    out = train_out.text
    assert re.search(r'remote worker 1 \(/w1\) silent for 3\.0 s: lost', out), out
    # Not a dead node of the launcher's (an episode the watchdog restarts because a joining
    # worker missed its step 0 is fine).
    assert not re.search(r'curla train: restart \d+ of at most', out), out
    assert not (run_dir / launch.RESTARTS).exists()
    records = read_records(run_dir / 'metrics.csv')
    assert sorted(r.episode for r in records) == list(range(len(records)))   # no hole
    assert sum(r.steps for r in records) == 800 and max(r.total_steps for r in records) == 800
    # Worker 1's episode under way ended aborted; after it only worker 0 ran.
    ones = [r for r in records if r.worker == 1]
    assert ones[-1].termination.value == 'aborted'
    assert all(r.termination.value != 'aborted' for r in records if r.worker == 0)
    after = records[records.index(ones[-1]) + 1:]
    assert after and {r.worker for r in after} == {0}
    assert len(records) > killed_at
