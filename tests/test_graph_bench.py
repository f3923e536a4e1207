"""`curla graph bench --train`: what each timed graph runs, and how its ratio is taken."""

import pytest

from curla_trainer import launch
from curla_trainer.ros.bench import TRAIN_PARTS, _train_variant, ratios_to_bare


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
