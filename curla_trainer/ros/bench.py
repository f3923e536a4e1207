"""`curla graph bench`: the four-process lockstep graph against the same loop in-process.

Both loops run the same cores on the same machine in one command (sim, encoder, trainer,
agent in the graph's order); the graph's rate is counted from /vehicle/status messages
seen by a probe node, after a warm-up.
"""

import contextlib
import os
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
import yaml
from sensor_msgs.msg import JointState

from curla_sim.ros import topics
from curla_sim.ros.common import lean_subscription, make_executor, spin_until
from curla_sim.ros.procs import NodeProcess, stop_all
from curla_sim.track import DEFAULT_TRACK
from curla_trainer import launch


def _weights(tmp: Path, weights: str | None) -> tuple[str, str]:
    """(target, path) of the encoder weights: given, shipped, or untrained as a fallback."""
    from curla_agent.vae.config import Target
    from curla_agent.vae.weights_io import shipped_path

    if weights:
        return 'segmentation', weights
    path = shipped_path(Target.SEGMENTATION)
    if path.exists():
        return 'segmentation', str(path)
    import torch

    from curla_agent.vae.config import VAEConfig
    from curla_agent.vae.model import VAE
    from curla_agent.vae.weights_io import export

    torch.manual_seed(0)
    print('graph bench: no shipped VAE weights; timing an untrained encoder (same cost)')
    return 'segmentation', str(export(VAE(VAEConfig()), tmp)['encoder'])


def _inprocess(steps: int, weights: str, track: str, traffic: int) -> float:
    import torch

    from curla_agent.online import OnlineAgent
    from curla_agent.vae.encoder import load_encoder
    from curla_sim.world import SimConfig, World
    from curla_trainer.curriculum import CurriculumConfig
    from curla_trainer.inprocess import run_steps
    from curla_trainer.trainer import TrainerConfig, TrainerCore

    torch.set_num_threads(1)
    world = World(SimConfig(track=track))
    encoder = load_encoder(path=Path(weights))
    agent = OnlineAgent()
    config = TrainerConfig(curriculum=CurriculumConfig(train_episodes=10**6, eval_every=0,
                                                       traffic=traffic, switch_episode=0),
                           tensorboard=False)
    core = TrainerCore(config, world.track.length)
    try:
        return run_steps(world, encoder, agent, core, steps)
    finally:
        world.close()


def bench_graph(steps: int, track: str = DEFAULT_TRACK, traffic: int = 0, warmup: int = 50,
                weights: str | None = None, pin: bool = True, train: bool = False,
                parts: bool = False, rounds: int = 1) -> dict:
    """Steps/s of the graph and of the in-process loop, measured in one run.

    The graph's nodes get `curla train`'s CPU affinities unless `pin` is False; the
    in-process loop runs unpinned (it is one thread). With `train`, the comparison is
    instead the training graph (PPO updates, the recorder node, TensorBoard, metrics and
    checkpoints, as `curla train` runs it) against the bare graph (the same nodes
    evaluating: no learning, nothing recorded), bare - train - bare. With `parts`, the
    training graph is built up one part at a time (TRAIN_PARTS), each timed, to say which
    part costs what.
    """
    with tempfile.TemporaryDirectory() as tmp, launch.private_domain() as (domain, _):
        # The nodes and this process's probe meet on the run's own domain.
        os.environ['ROS_DOMAIN_ID'] = domain
        tmp = Path(tmp)
        target, weights = _weights(tmp, weights)
        params = launch.load_yaml(launch.DEFAULT_PARAMS)
        launch.node_params(params, 'curla_encoder').update(target=target, weights=weights)
        trainer = launch.node_params(params, 'curla_trainer')
        trainer.update(train_episodes=10**6, eval_every=0, traffic=traffic, switch_episode=0,
                       track=track, checkpoint_every=10**6)
        launch.node_params(params, 'curla_sim')['track'] = track
        names = [node for node, _ in (launch.RECORDER, *launch.NODES)]
        plan = launch.cpu_plan(names) if pin else {}
        if train or parts:
            return _bench_train(params, tmp, steps, warmup, plan, track, traffic, parts,
                                rounds)
        inproc_a = _inprocess(steps // 2, weights, track, traffic)
        graph_rate = _time_graph(params, tmp / 'graph', steps, warmup, plan)
        inproc_b = _inprocess(steps - steps // 2, weights, track, traffic)
    inproc = 2.0 / (1.0 / inproc_a + 1.0 / inproc_b)
    return {
        'steps': steps, 'track': track, 'traffic': traffic,
        'graph_steps_per_s': round(graph_rate, 1), 'inprocess_steps_per_s': round(inproc, 1),
        'ratio': round(graph_rate / inproc, 3), 'target_ratio': 0.8,
        'cpu_plan': {node: sorted(cpus) for node, cpus in plan.items()},
    }


TRAIN_PARTS = ('learn', 'files', 'tensorboard', 'bag')
"""What `curla train` adds to the bare graph, in the order `--train-parts` adds them:
PPO updates; metrics, trainer state and checkpoints every 10 episodes; TensorBoard; the
recorder node and its bag."""


def _train_variant(params: dict, tmp: Path, parts: Sequence[str]) -> dict:
    """`params` with the parts of training in `parts` switched on (none: the bare graph)."""
    import copy

    out = copy.deepcopy(params)
    trainer, agent = (launch.node_params(out, node) for node in ('curla_trainer', 'curla_agent'))
    if 'learn' not in parts:
        trainer['evaluate_episodes'] = 10**6   # every episode an evaluation: no learning
    run_dir = tmp / 'run'
    if 'files' in parts:
        trainer.update(run_dir=str(run_dir), checkpoint_every=10)
        agent['checkpoint_dir'] = str(run_dir / 'checkpoints')
    if 'tensorboard' in parts:
        agent['tensorboard_dir'] = str(run_dir / 'tb')
    if 'bag' in parts:
        launch.set_bag(out, tmp / 'bag')
    return out


def ratios_to_bare(rates: Sequence[float], bares: Sequence[float]) -> list[float]:
    """Each timed rate over the bare graph's, the bare runs timed around it.

    rates[i] was timed between bares[i] and bares[i + 1] (harmonic mean, so drift on a
    shared machine cancels to first order); with only two bares, every rate was timed
    between the two.
    """
    def mean(a: float, b: float) -> float:
        return 2.0 / (1.0 / a + 1.0 / b)

    if len(bares) == 2:
        return [rate / mean(*bares) for rate in rates]
    if len(bares) != len(rates) + 1:
        raise ValueError(f'{len(rates)} timed rates need {len(rates) + 1} bare runs around '
                         f'them (or 2), got {len(bares)}')
    return [rate / mean(a, b) for rate, a, b in zip(rates, bares, bares[1:], strict=False)]


def _bench_train(params: dict, tmp: Path, steps: int, warmup: int, plan: dict, track: str,
                 traffic: int, parts: bool = False, rounds: int = 1) -> dict:
    """Bare - train - bare, `rounds` times (neighbours share a bare); `parts`: the ladder.

    With `parts`, bare - each prefix of TRAIN_PARTS - bare. Each training figure is held
    against the bare runs either side of it (ratios_to_bare); train_ratio is the median
    over the rounds.
    """
    ladders = ([TRAIN_PARTS[:k + 1] for k in range(len(TRAIN_PARTS))] if parts
               else [TRAIN_PARTS] * rounds)
    bare = _train_variant(params, tmp, ())
    bares = [_time_graph(bare, tmp / 'bare_0', steps // 2, warmup, plan)]
    rates = []
    for i, ladder in enumerate(ladders):
        name = f'{i}_' + '+'.join(ladder)
        rates.append(_time_graph(_train_variant(params, tmp / name, ladder), tmp / name,
                                 steps, warmup, plan))
        last = i == len(ladders) - 1
        if not parts or last:
            bares.append(_time_graph(bare, tmp / f'bare_{i + 1}',
                                     steps - steps // 2 if last else steps, warmup, plan))
    ratios = ratios_to_bare(rates, bares)
    bare_rate = len(bares) / sum(1.0 / b for b in bares)
    result = {
        'steps': steps, 'track': track, 'traffic': traffic,
        'train_steps_per_s': round(float(statistics.median(rates)), 1),
        'bare_graph_steps_per_s': round(bare_rate, 1),
        'train_ratio': round(float(statistics.median(ratios[-1:] if parts else ratios)), 3),
        'target_train_ratio': 0.85,
        'bare_runs_steps_per_s': [round(b, 1) for b in bares],
        'cpu_plan': {node: sorted(cpus) for node, cpus in plan.items()},
    }
    if parts:
        # Each rung's ratio to the bare graph, and the milliseconds a step it adds to the
        # rung below it (the bare graph below the first).
        names = ['+'.join(ladder) for ladder in ladders]
        result['parts_ratio'] = {n: round(r, 3) for n, r in zip(names, ratios, strict=True)}
        below, added = bare_rate, {}
        for name, rate in zip(names, rates, strict=True):
            added[name.split('+')[-1]] = round(1e3 / rate - 1e3 / below, 2)
            below = rate
        result['parts_ms_per_step'] = added
    else:
        result['train_runs_steps_per_s'] = [round(r, 1) for r in rates]
        result['train_ratios'] = [round(r, 3) for r in ratios]
    return result


def _time_graph(params: dict, tmp: Path, steps: int, warmup: int, plan: dict) -> float:
    """Start the four nodes on `params`, count /vehicle/status after `warmup`; steps/s."""
    tmp.mkdir(parents=True, exist_ok=True)
    params_file = tmp / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params))
    procs = [NodeProcess(node, launch.node_argv(module, node, params_file),
                         str(tmp / f'{node}.log'), cpus=plan.get(node))
             for node, module in launch.graph_processes(params)]
    # The probe counting steps is a fifth process: it shares the CPUs of the nodes
    # without their own, so that it never preempts the encoder either.
    own_cpus = os.sched_getaffinity(0)
    if plan:
        os.sched_setaffinity(0, plan['curla_trainer'])
    try:
        with status_probe('curla_graph_bench') as (executor, count):
            def tails() -> dict[str, str]:
                return {p.name: (tmp / f'{p.name}.log').read_text()[-800:] for p in procs}

            if not spin_until(executor, lambda: count[0] >= warmup, 120.0):
                raise RuntimeError(
                    f'the graph did not reach {warmup} steps in 120 s: {tails()}')
            start, t0 = count[0], time.perf_counter()
            while count[0] < start + steps:
                seen = count[0]
                if not spin_until(executor, lambda seen=seen: count[0] > seen, 30.0):
                    raise RuntimeError(f'the graph stalled after {seen - start} timed steps '
                                       f'(none for 30 s): {tails()}')
            return (count[0] - start) / (time.perf_counter() - t0)
    finally:
        stop_all(procs)
        os.sched_setaffinity(0, own_cpus)


@contextlib.contextmanager
def status_probe(name: str):
    """A node in this process counting /vehicle/status: yields (executor, [count]).

    How the benchmarks (graph bench, bench/soak.py) measure the lockstep rate from outside
    the graph: one status per step.
    """
    rclpy.init()
    probe = rclpy.create_node(name)
    count = [0]
    lean_subscription(probe, JointState, topics.STATUS,
                      lambda _: count.__setitem__(0, count[0] + 1))
    executor = make_executor()
    executor.add_node(probe)
    try:
        yield executor, count
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
