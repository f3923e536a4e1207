"""`curla graph bench --train` and `--workers`: what each timed graph runs, and how its
ratio is taken."""

import pytest

from curla_trainer import launch
from curla_trainer.ros.bench import (
    TRAIN_PARTS,
    _train_variant,
    _workers_variant,
    learning_off_horizon,
    ratios_to_bare,
    worker_status_topics,
    workers_speedup,
)


@pytest.mark.unit
def test_each_rate_is_held_against_the_bare_runs_around_it():
    # drift: the bare graph sped up from 100 to 120 steps/s over the run
    assert ratios_to_bare([90.0, 99.0], [100.0, 110.0, 120.0]) == pytest.approx(
        [90.0 / (2 / (1 / 100 + 1 / 110)), 99.0 / (2 / (1 / 110 + 1 / 120))])
    assert ratios_to_bare([80.0, 60.0], [100.0, 100.0]) == pytest.approx([0.8, 0.6])
    with pytest.raises(ValueError, match='3 bare runs'):
        ratios_to_bare([1.0, 2.0], [1.0, 2.0, 3.0, 4.0])


@pytest.mark.unit
def test_the_ladder_switches_on_one_part_of_training_at_a_time(tmp_path):
    params = launch.load_yaml(launch.DEFAULT_PARAMS)

    def parts_of(variant):
        trainer = launch.node_params(variant, 'curla_trainer')
        agent = launch.node_params(variant, 'curla_agent')
        on = {'learn': trainer.get('evaluate_episodes') != 10**6,
              'files': bool(trainer.get('run_dir')) and bool(agent.get('checkpoint_dir')),
              'tensorboard': bool(agent.get('tensorboard_dir')),
              'bag': [n for n, _ in launch.graph_processes(variant)][0] == launch.RECORDER[0]}
        return {part for part, is_on in on.items() if is_on}

    assert parts_of(_train_variant(params, tmp_path, ())) == set()
    for k in range(len(TRAIN_PARTS)):
        assert parts_of(_train_variant(params, tmp_path, TRAIN_PARTS[:k + 1])) == set(
            TRAIN_PARTS[:k + 1])
    assert params == launch.load_yaml(launch.DEFAULT_PARAMS)   # left as they were


@pytest.mark.unit
def test_every_workers_status_is_counted_under_its_namespace():
    assert worker_status_topics(1) == ['/vehicle/status']
    assert worker_status_topics(3) == ['/w0/vehicle/status', '/w1/vehicle/status',
                                       '/w2/vehicle/status']


@pytest.mark.unit
def test_the_workers_speedup_is_held_against_one_worker_before_and_after():
    # one worker 50 then 60 steps/s around two workers' 88 in all
    assert workers_speedup(88.0, [50.0, 60.0]) == pytest.approx(88.0 / (2 / (1 / 50 + 1 / 60)))
    assert workers_speedup(75.0, [50.0, 50.0]) == pytest.approx(1.5)


@pytest.mark.unit
@pytest.mark.parametrize('workers', [1, 2, 3])
def test_the_workers_bare_graph_trains_every_worker_and_never_learns(tmp_path, workers):
    from curla_agent.ppo.config import PPOConfig

    params = launch.load_yaml(launch.DEFAULT_PARAMS)
    launch.set_bag(params, tmp_path / 'bag')  # even one asked for is dropped
    horizon = learning_off_horizon(1000, 50)
    variant = _workers_variant(params, workers, horizon)
    trainer, agent = (launch.node_params(variant, node)
                      for node in ('curla_trainer', 'curla_agent'))
    # the processes curla train starts for that many workers, with no recorder
    labels = [label for label, _ in launch.graph_processes(variant)]
    assert launch.run_workers(variant) == workers and launch.RECORDER[0] not in labels
    assert len(labels) == 2 * workers + 2
    # every worker trains (over the graph evaluation runs on worker 0 only) ...
    assert not trainer.get('evaluate_episodes') and agent['mode'] == 'train'
    assert agent.get('workers', 1) == workers    # the agent acts for each one
    # ... and no stream fills in a timed run: the agent never updates
    assert horizon > 2 * (1000 + 50) and horizon > PPOConfig().horizon
    assert agent['horizon'] == horizon
    assert not trainer.get('run_dir') and not agent.get('tensorboard_dir')
    if workers > 1:  # the namespaced sections the workers' nodes read
        assert f'/w{workers - 1}/curla_sim' in launch.graph_params(variant)
    assert launch.node_params(params, 'curla_trainer').get('workers', 1) == 1  # left as is


@pytest.mark.unit
@pytest.mark.parametrize('argv, message', [
    (['--workers', '0'], '--workers 0: give 1 or more'),
    (['--workers', '2', '--train'], 'does not combine with --train'),
    (['--workers', '2', '--train-parts'], 'does not combine with --train'),
])
def test_graph_bench_refuses_workers_it_cannot_time(capsys, argv, message):
    from curla_trainer.cli import main

    assert main(['graph', 'bench'] + argv) == 1 and message in capsys.readouterr().err


@pytest.mark.graph
def test_graph_bench_times_two_workers_against_one_and_counts_each():
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, '-m', 'curla_trainer.cli', 'graph', 'bench',
                          '--workers', '2', '--steps', '100', '--json'],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result['workers'] == 2 and result['target_workers_speedup'] == 1.5
    assert len(result['per_worker_steps_per_s']) == 2
    assert all(rate > 0 for rate in result['per_worker_steps_per_s'])
    assert len(result['one_worker_runs_steps_per_s']) == 2
    assert result['workers_steps_per_s'] == pytest.approx(
        sum(result['per_worker_steps_per_s']), abs=0.2)
    assert result['workers_speedup'] == pytest.approx(
        result['workers_steps_per_s'] / result['one_worker_steps_per_s'], rel=0.01)
    assert {'cpu_plan', 'one_worker_cpu_plan', 'agent_horizon'} <= set(result)


@pytest.mark.unit
def test_the_ladder_reports_its_top_rung_as_training(monkeypatch, tmp_path):
    from curla_trainer.ros import bench

    rates = {'bare_0': 100.0, '0_learn': 96.0, '1_learn+files': 95.0,
             '2_learn+files+tensorboard': 94.0, '3_learn+files+tensorboard+bag': 70.0,
             'bare_4': 100.0}
    monkeypatch.setattr(bench, '_time_graph', lambda params, d, *a: rates[d.name])
    out = bench._bench_train(launch.load_yaml(launch.DEFAULT_PARAMS), tmp_path, 100, 10, {},
                             'highway', 0, parts=True)
    assert out['train_steps_per_s'] == 70.0 and out['train_ratio'] == 0.7
    assert out['parts_ratio']['learn'] == 0.96
    assert out['parts_ms_per_step']['bag'] == pytest.approx(1e3 / 70 - 1e3 / 94, abs=0.01)
