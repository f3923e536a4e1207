"""`curla drive` and `curla train --seed` over the four-node graph, against in-process."""

import json
import os
import re
import subprocess
import sys

import pytest
import yaml

pytestmark = pytest.mark.graph


def _curla(*args, cwd):
    # The session's ROS_DOMAIN_ID (conftest), localhost discovery: the nodes inherit both.
    return subprocess.run([sys.executable, '-m', 'curla_trainer.cli', *map(str, args)], cwd=cwd,
                          env=dict(os.environ), capture_output=True, text=True, timeout=300)


def _restarts(run):
    log = run / 'logs' / 'curla_trainer.log'
    return log.read_text().count('restarting the episode') if log.exists() else 0


@pytest.fixture(scope='module')
def drive(tiny_run, tmp_path_factory):
    """One `curla drive` of the tiny run: 1 episode capped at 60 steps, a GIF and a bag."""
    root = tmp_path_factory.mktemp('drive')
    out = _curla('drive', '--agent', tiny_run, '--max-episode-steps', 60, '--episodes', 1,
                 '--gif', root / 'd.gif', '--out', root / 'run', '--bag', root / 'bag', cwd=root)
    return out, root


def test_drive_summary_equals_the_in_process_evaluation(drive, tiny_run):
    from curla_trainer.evaluate import evaluate, resolve_agent
    from curla_trainer.metrics import read_records

    out, root = drive
    assert out.returncode == 0, out.stdout + out.stderr
    summary = json.loads((root / 'run' / 'summary.json').read_text())
    row, = summary['episodes']
    # drive's defaults: 1 lap, expected action, seed 0, no traffic
    live, = evaluate(resolve_agent(str(tiny_run)), 1, laps=1.0, max_episode_steps=60,
                     echo=None)
    assert {k: row[k] for k in ('laps', 'steps', 'episode_return', 'termination')} == {
        'laps': live.laps, 'steps': live.steps, 'episode_return': live.episode_return,
        'termination': live.termination.value}
    assert (row['steps'], row['termination'], row['eval']) == (60, 'step_cap', True)
    assert (summary['n_episodes'], summary['laps_mean']) == (1, live.laps)
    # metrics.csv of the drive holds the same row
    record, = read_records(root / 'run' / 'metrics.csv')
    assert record.as_row() == row


def test_drive_writes_a_chase_gif(drive):
    from PIL import Image

    out, root = drive
    assert out.returncode == 0, out.stdout + out.stderr
    reported = re.search(r'curla drive: (\d+) frames at ', out.stdout)
    assert reported, out.stdout
    with Image.open(root / 'd.gif') as gif:
        assert gif.n_frames == int(reported.group(1)) > 5
        sizes = set()
        for i in range(gif.n_frames):
            gif.seek(i)
            sizes.add(gif.size)
    assert sizes == {(320, 180)}


def test_drive_bag_reproduces_the_record(drive):
    from curla_trainer.bag.analyze import analyze_bag, compare_records
    from curla_trainer.metrics import read_records

    out, root = drive
    assert out.returncode == 0, out.stdout + out.stderr
    live, = read_records(root / 'run' / 'metrics.csv')
    analyses, warnings = analyze_bag(root / 'bag')
    assert not warnings
    assert len(analyses) == 1
    assert compare_records(analyses[0].record, live) == {}
    assert analyses[0].complete


def test_train_seed_seeds_the_agent_over_the_graph(tiny_train, tmp_path):
    from curla_trainer.metrics import read_records

    # 300 steps: two PPO updates (at 128 and 256), so the twin check below covers learning.
    twin = tmp_path / 'inprocess'
    tiny_train(twin, seed=1, total_steps=300)
    rows = {}
    for seed in (1, 2):
        out = _curla('train', '--run', f's{seed}', '--seed', seed, '--total-steps', 300,
                     '--max-episode-steps', 60, '--eval-every', 0, '--no-bag', cwd=tmp_path)
        run = tmp_path / 'runs' / f's{seed}'
        assert out.returncode == 0, out.stdout + out.stderr
        params = yaml.safe_load((run / 'params.yaml').read_text())
        assert params['curla_agent']['ros__parameters']['seed'] == seed
        rows[seed] = [{**r.as_row(), 'wall_time_s': None}
                      for r in read_records(run / 'metrics.csv')]
        if seed == 1 and not _restarts(run):
            # the twin is the same run in-process: the graph matches it row for row, PPO
            # updates included (a restarted step 0 would draw one more action sample).
            assert rows[1] == [{**r.as_row(), 'wall_time_s': None}
                               for r in read_records(twin / 'metrics.csv')]
    stage1 = {seed: [r for r in rows[seed] if r['stage'] == 1] for seed in rows}
    # the switch at round(300 * 1500 / 3500) = 129 steps: episodes end at 60, 120, 180
    assert len(stage1[1]) == len(stage1[2]) == 3
    # An empty road in stage 1: only the agent's seed can make these differ (see
    # test_eval_cli.test_the_episode_seed_alone_does_not_change_an_empty_road).
    for a, b in zip(stage1[1], stage1[2], strict=True):
        assert a['laps'] != b['laps'] and a['episode_return'] != b['episode_return']


def test_both_evaluation_actions_through_the_graph_equal_in_process(tiny_train, tmp_path):
    """The trainer node hands each pass's action to the agent node, as run_episode does."""
    from curla_trainer import launch
    from curla_trainer.metrics import read_records

    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    trainer = launch.node_params(base, 'curla_trainer')
    trainer['eval_actions'] = ['mean', 'expected']
    params_file = tmp_path / 'both.yaml'
    params_file.write_text(yaml.safe_dump(base))
    twin = tmp_path / 'inprocess'
    tiny_train(twin, seed=3, base=base, total_steps=80, max_episode_steps=40, eval_every=1)
    out = _curla('train', '--run', 'both', '--seed', 3, '--total-steps', 80,
                 '--max-episode-steps', 40, '--eval-every', 1, '--no-bag', '--params',
                 params_file, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    run = tmp_path / 'runs' / 'both'
    rows = [{**r.as_row(), 'wall_time_s': None} for r in read_records(run / 'metrics.csv')]
    evals = [r for r in rows if r['eval']]
    assert [r['eval_action'] for r in evals] == ['mean', 'expected'] * 2
    # the same seed, two actions: the passes drive differently
    assert evals[0]['seed'] == evals[1]['seed']
    assert evals[0]['episode_return'] != evals[1]['episode_return']
    if not _restarts(run):
        assert rows == [{**r.as_row(), 'wall_time_s': None}
                        for r in read_records(twin / 'metrics.csv')]
