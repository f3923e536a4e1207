"""Test-wide setup: an isolated ROS 2 domain per test session, localhost discovery only.

In-process node tests use `ros_context` (a fresh rclpy Context per test) or `ros` (that
Context plus one SingleThreadedExecutor that spins the nodes added to it); nodes take
`context=ros.context` and their parameters as `parameter_overrides`.
"""

import os
import random
import time

import pytest

# Set before anything imports rclpy, so every context and child process inherits them.
# 101-232: clear of the 1-100 that `curla train` reserves for runs without a domain.
os.environ.setdefault('ROS_DOMAIN_ID', str(random.Random(os.getpid()).randint(101, 232)))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('OMP_NUM_THREADS', '1')


@pytest.fixture
def ros_context():
    """A fresh rclpy Context: initialised for this test, shut down after it."""
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class RosGraph:
    """In-process nodes on one Context, spun by one SingleThreadedExecutor (`ros` fixture)."""

    def __init__(self, context):
        from rclpy.executors import SingleThreadedExecutor

        self.context = context
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = []

    def add(self, node):
        """Spin `node` with the others; it is destroyed at close(). Returns it."""
        self.executor.add_node(node)
        self.nodes.append(node)
        return node

    def node(self, name: str):
        """A plain rclpy node (a probe, a stand-in peer) on this Context, added."""
        import rclpy

        return self.add(rclpy.create_node(name, context=self.context))

    def spin_once(self, timeout_sec: float = 0.02) -> None:
        """One executor step (waits up to `timeout_sec` for work)."""
        self.executor.spin_once(timeout_sec=timeout_sec)

    def spin_until(self, condition, timeout: float = 5.0) -> bool:
        """Spin until `condition()` holds or `timeout` s pass; returns condition()."""
        end = time.monotonic() + timeout
        while not condition() and time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
        return bool(condition())

    def spin_for(self, seconds: float) -> None:
        """Spin for `seconds` (to see that nothing more arrives)."""
        self.spin_until(lambda: False, timeout=seconds)

    def close(self) -> None:
        """Stop the executor and destroy the added nodes, newest first (idempotent)."""
        if self.executor is None:
            return
        self.executor.shutdown()
        self.executor = None
        while self.nodes:
            self.nodes.pop().destroy_node()


@pytest.fixture
def ros(ros_context):
    """A `RosGraph` on `ros_context`: closed (nodes destroyed) before the Context shuts down."""
    graph = RosGraph(ros_context)
    try:
        yield graph
    finally:
        graph.close()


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
