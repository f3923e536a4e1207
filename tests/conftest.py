"""Test-wide setup: an isolated ROS 2 domain per test session, localhost discovery only."""

import os
import random

import pytest

# Set before anything imports rclpy, so every context and child process inherits them.
# 101-232: clear of the 1-100 that `curla train` reserves for runs without a domain.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(101, 232)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('OMP_NUM_THREADS', '1')


def _tiny_train(run_dir, seed=1, base=None, **overrides):
    """`curla train --in-process` of 150 steps (60 a episode, no evaluations) into run_dir.

    Writes params.yaml as `curla train` does, so the run is an `--agent RUN_DIR`.
    Returns the resolved params.
    """
    from curla_trainer import launch
    from curla_trainer.inprocess import train

    params = launch.resolve(
        base if base is not None else launch.load_yaml(launch.DEFAULT_PARAMS), None,
        {'total_steps': 150, 'max_episode_steps': 60, 'eval_every': 0, 'seed': seed,
         **overrides}, run_dir=run_dir, bag_dir=None, resume=False)
    launch.write_params(params, run_dir)
    assert train(params, run_dir, echo=lambda line: None) == 0
    return params


@pytest.fixture(scope='session')
def tiny_run(tmp_path_factory):
    """A finished 150-step in-process run of seed 1 (shared: it takes a few seconds)."""
    run = tmp_path_factory.mktemp('tiny') / 'run'
    _tiny_train(run, seed=1)
    return run


@pytest.fixture(scope='session')
def tiny_train():
    """The function that makes `tiny_run`: tiny_train(run_dir, seed, base=None, **overrides)."""
    return _tiny_train
