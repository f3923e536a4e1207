"""One multi-process graph test: `curla train` through all four nodes, then its bag."""

import json
import os
import re
import subprocess
import sys

import pytest
import yaml

pytestmark = pytest.mark.graph


@pytest.fixture(scope='module')
def params_file(tmp_path_factory):
    # Untrained VAE weights: this test is about the graph, not about what it learns.
    import torch

    from curla_agent.vae.config import Target, VAEConfig
    from curla_agent.vae.model import VAE
    from curla_agent.vae.weights_io import export
    from curla_trainer.launch import DEFAULT_PARAMS

    root = tmp_path_factory.mktemp('graph')
    torch.manual_seed(0)
    paths = export(VAE(VAEConfig(target=Target.RGB)), root / 'weights')
    params = yaml.safe_load(DEFAULT_PARAMS.read_text())
    params['curla_encoder']['ros__parameters'].update(target='rgb',
                                                      weights=str(paths['encoder']))
    path = root / 'params.yaml'
    path.write_text(yaml.safe_dump(params))
    return path


def _curla(*args, cwd):
    env = {**os.environ, 'ROS_DOMAIN_ID': str(60 + os.getpid() % 30)}
    return subprocess.run([sys.executable, '-m', 'curla_trainer.cli', *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def _frames_by_episode(bag, namespace=''):
    """(sim episode, evaluation) -> (the steps recorded, the steps whose frame is in the bag).

    Of one worker's topics (under `namespace` with several)."""
    from curla_sim.ros import topics
    from curla_trainer.bag.cdr import joint_state_values, leading_stamp_ns
    from curla_trainer.bag.reader import BagReader

    status, image = (topics.scoped(t, namespace) for t in (topics.STATUS, topics.IMAGE))
    steps, frames = {}, []
    for msg in BagReader(bag).messages([status, image]):
        if msg.topic == status:
            stamp, v = joint_state_values(msg.data)
            steps[stamp] = (int(v['episode']), v['eval'] >= 0.5, int(v['step']))
        else:
            frames.append(leading_stamp_ns(msg.data))
    out = {}
    for episode, evaluation, step in steps.values():
        out.setdefault((episode, evaluation), (set(), set()))[0].add(step)
    for stamp in frames:
        episode, evaluation, step = steps[stamp]
        out[(episode, evaluation)][1].add(step)
    return out


def test_train_runs_the_curriculum_over_the_graph_and_its_bag_matches(params_file, tmp_path):
    common = ['--params', str(params_file), '--runs-dir', 'runs', '--bags-dir', 'bags',
              '--max-episode-steps', '60', '--switch-episode', '2', '--eval-every', '2']
    out = _curla('train', '--run', 'g', '--episodes', '3', *common, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    run, bag = tmp_path / 'runs' / 'g', tmp_path / 'bags' / 'g'
    from curla_trainer.metrics import read_records

    records = read_records(run / 'metrics.csv')
    # 3 training episodes and the evaluation earned after the 2nd, in order; stage 2 from 2.
    assert [(r.episode, r.evaluation, r.train_episode, r.stage) for r in records] == [
        (0, False, 0, 1), (1, False, 1, 1), (2, True, 2, 2), (3, False, 2, 2)]
    assert all(r.steps > 0 and r.termination.value != 'aborted' for r in records)
    assert (run / 'checkpoints').is_dir() and (run / 'trainer_state.json').exists()
    assert sorted(p.name for p in (run / 'figures').glob('*.png'))

    # The bag alone reproduces every live record, field for field.
    from curla_trainer.bag.analyze import analyze_bag, compare_records

    analyses, warnings = analyze_bag(bag)
    assert not warnings
    assert len(analyses) == len(records)
    for analysis, live in zip(analyses, records, strict=True):
        assert analysis.complete
        assert compare_records(analysis.record, live) == {}
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in info['rosbag2_bagfile_information']['topics_with_message_count']}
    states = sum(r.steps + 1 for r in records)
    # A first step 0 that one node missed while its subscription was still matching is
    # restarted by the trainer (it logs each); that lone step 0 stays in the bag.
    restarts = (run / 'logs' / 'curla_trainer.log').read_text().count(
        'no answer to step 0 within 2 s; restarting the episode')
    assert restarts <= 1
    assert counts['/vehicle/status'] == states + restarts
    assert counts['/trainer/reward'] == states + restarts
    # no control on a done state (nor, perhaps, on a restarted step 0)
    assert states - len(records) <= counts['/vehicle/control'] <= states - len(records) + restarts
    # The recorder (a process of its own) kept every frame of the evaluation episode and
    # every 10th of the training ones, knowing each episode's kind from the statuses alone.
    frames = _frames_by_episode(bag)
    by_kind = {}
    for (_, evaluation), (steps, kept) in frames.items():
        every = 1 if evaluation else 10
        assert kept == {k for k in steps if k % every == 0}, (evaluation, sorted(kept))
        by_kind[evaluation] = by_kind.get(evaluation, 0) + 1
    assert by_kind[True] >= 1 and by_kind[False] >= 3
    assert counts['/camera/image_raw'] == sum(len(kept) for _, kept in frames.values())

    # Resume: the same run continues with the same counters for one more episode.
    state = json.loads((run / 'trainer_state.json').read_text())
    assert state['state']['episodes_done'] == 4
    out = _curla('train', '--resume', str(run), '--episodes', '4', '--bags-dir', 'bags',
                 cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    records = read_records(run / 'metrics.csv')
    assert [(r.episode, r.evaluation, r.train_episode, r.stage) for r in records][4:] == [
        (4, False, 3, 2), (5, True, 4, 2)]


def test_train_with_two_workers_runs_a_sim_and_an_encoder_each_and_trains_the_budget(
        params_file, tmp_path):
    # A horizon of 64 a worker: updates come often, and at the end one worker has no
    # episode while the other's stream fills; the agent is told and does not hold it.
    params = yaml.safe_load(params_file.read_text())
    params['curla_agent']['ros__parameters'].update(horizon=64, batch_size=32)
    (tmp_path / 'params.yaml').write_text(yaml.safe_dump(params))
    out = _curla('train', '--run', 'w', '--workers', '2', '--params', 'params.yaml',
                 '--runs-dir', 'runs', '--bags-dir', 'bags', '--total-steps', '400',
                 '--max-episode-steps', '40', '--eval-every-steps', '200', cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    run = tmp_path / 'runs' / 'w'
    from curla_trainer.metrics import read_records

    records = read_records(run / 'metrics.csv')
    train = [r for r in records if not r.evaluation]
    assert {r.worker for r in train} == {0, 1}
    assert sorted(r.episode for r in records) == list(range(len(records)))  # no gaps
    assert sum(r.steps for r in train) == 400 and max(r.total_steps for r in records) == 400
    assert all(r.termination.value != 'aborted' for r in records)
    # the rounds (at 200 and 400 training steps) ran on worker 0
    evals = [r for r in records if r.evaluation]
    assert [r.total_steps >= 200 for r in evals] == [True, True]
    assert all(r.worker == 0 for r in evals)
    state = json.loads((run / 'trainer_state.json').read_text())['state']
    assert state['train_steps'] == 400 and state['episodes_done'] == len(records)
    logs = {p.name: p.read_text() for p in (run / 'logs').iterdir()}
    assert {'curla_sim.w0.log', 'curla_sim.w1.log', 'curla_encoder.w0.log',
            'curla_encoder.w1.log', 'curla_agent.log', 'curla_trainer.log'} <= set(logs)
    assert logs['curla_agent.log'].count(']: update ') >= 2
    # a held worker released for an idle one waited 0 s, never hold_timeout_s (5 s)
    waits = re.findall(r'held workers waited ([\d.]+) s', logs['curla_agent.log'])
    assert all(float(w) < 1.0 for w in waits), waits
    assert 'WARN' not in logs['curla_trainer.log'], logs['curla_trainer.log']

    # The bag records both workers: the analysis gives back metrics.csv, every episode of
    # each worker, field for field ...
    bag = tmp_path / 'bags' / 'w'
    out = _curla('bag', 'analyze', str(bag), '--json', '--compare', str(run / 'metrics.csv'),
                 cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert f'compared {len(records)} episodes' in out.stderr and ': 0 differ' in out.stderr
    rows = json.loads(out.stdout)
    assert all(r['complete'] for r in rows)
    assert sorted((r['episode'], r['worker']) for r in rows) == sorted(
        (r.episode, r.worker) for r in records)
    # ... and each worker's frames were kept by that worker's own episodes' kind
    for k in (0, 1):
        frames = _frames_by_episode(bag, f'/w{k}')
        assert sum(len(steps) for steps, _ in frames.values()) >= sum(
            r.steps + 1 for r in records if r.worker == k)
        for (_, evaluation), (steps, kept) in frames.items():
            every = 1 if evaluation else 10
            assert kept == {s for s in steps if s % every == 0}, (k, evaluation, sorted(kept))
        assert any(evaluation for _, evaluation in frames) == (k == 0)


def test_composed_nodes_run_the_same_episodes_as_a_process_each(params_file, tmp_path):
    # `--compose`: the sim and encoder in one process, the agent and trainer in another.
    # The same nodes on the same seeds: every episode field for field, the learning in
    # them included (a 128-step horizon: episode 3 acts with updated weights), and both
    # equal to the in-process loop. The evaluation (episode 2) switches the agent's mode
    # twice: the done step that completes episode 1's last transition may reach the agent
    # after the switch (it once made a graph run differ in the third digit, one in two).
    common = ['--params', str(params_file), '--runs-dir', 'runs', '--no-bag',
              '--max-episode-steps', '60', '--switch-episode', '2', '--eval-every', '2',
              '--episodes', '3']
    from curla_trainer.bag.analyze import compare_records
    from curla_trainer.metrics import read_records

    runs = {}
    for name, extra in (('inprocess', ['--in-process']), ('one', []),
                        ('composed', ['--compose'])):
        out = _curla('train', '--run', name, *common, *extra, cwd=tmp_path)
        assert out.returncode == 0, out.stdout + out.stderr
        runs[name] = read_records(tmp_path / 'runs' / name / 'metrics.csv')
    assert [(r.episode, r.evaluation, r.train_episode, r.stage) for r in runs['composed']] == [
        (0, False, 0, 1), (1, False, 1, 1), (2, True, 2, 2), (3, False, 2, 2)]
    for name in ('one', 'composed'):
        assert len(runs[name]) == 4
        for a, b in zip(runs['inprocess'], runs[name], strict=True):
            assert compare_records(a, b) == {}, name
    logs = {p.name for p in (tmp_path / 'runs' / 'composed' / 'logs').iterdir()}
    assert logs == {'curla_worker.log', 'curla_learner.log'}
    params = yaml.safe_load((tmp_path / 'runs' / 'composed' / 'params.yaml').read_text())
    assert params['curla_trainer']['ros__parameters']['compose'] is True
    assert 'nodes composed' in out.stdout
    # the trainer's progress lines reach the terminal from the composed process too
    assert re.search(r'episode +3 \[train\]', out.stdout), out.stdout


def test_the_range_sensor_reaches_the_agent_node_as_it_does_the_in_process_loop(
        params_file, tmp_path):
    # `range_sensor`: the agent reads gap_m and closing_mps from the sim's status, 5
    # measurements; episodes 2 and 3 are among the cars of stage 2. The graph's episodes
    # equal the in-process loop's field for field.
    params = yaml.safe_load(params_file.read_text())
    params['curla_agent']['ros__parameters']['range_sensor'] = True
    (tmp_path / 'params.yaml').write_text(yaml.safe_dump(params))
    common = ['--params', 'params.yaml', '--runs-dir', 'runs', '--no-bag',
              '--max-episode-steps', '60', '--switch-episode', '2', '--eval-every', '2',
              '--episodes', '3']
    from curla_trainer.bag.analyze import compare_records
    from curla_trainer.metrics import read_records

    runs = {}
    for name, extra in (('inprocess', ['--in-process']), ('graph', [])):
        out = _curla('train', '--run', name, *common, *extra, cwd=tmp_path)
        assert out.returncode == 0, out.stdout + out.stderr
        runs[name] = read_records(tmp_path / 'runs' / name / 'metrics.csv')
    assert len(runs['graph']) == 4 and runs['graph'][3].traffic == 20
    for a, b in zip(runs['inprocess'], runs['graph'], strict=True):
        assert compare_records(a, b) == {}
    agent_log = (tmp_path / 'runs' / 'graph' / 'logs' / 'curla_agent.log').read_text()
    assert 'dropped nothing' in agent_log, agent_log
