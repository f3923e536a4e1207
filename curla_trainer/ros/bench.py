"""`curla graph bench`: the four-process lockstep graph against the same loop in-process.

Both loops run the same cores on the same machine in one command (sim, encoder, trainer,
agent in the graph's order); the graph's rate is counted from /vehicle/status messages
seen by a probe node, after a warm-up. With `--workers N` it is instead the bare graph
of N rollout workers against the bare graph of one (`bench_workers`), every worker's
/w<k>/vehicle/status counted.
"""

import contextlib
import os
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import rclpy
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
                parts: bool = False, rounds: int = 1, workers: int = 1,
                compose: bool = False) -> dict:
    """Steps/s of the graph and of the in-process loop, measured in one run.

    The graph's nodes get `curla train`'s CPU affinities unless `pin` is False; the
    in-process loop runs unpinned (it is one thread). With `train`, the comparison is
    instead the training graph (PPO updates, the recorder node, TensorBoard, metrics and
    checkpoints, as `curla train` runs it) against the bare graph (the same nodes
    evaluating: no learning, nothing recorded), bare - train - bare. With `parts`, the
    training graph is built up one part at a time (TRAIN_PARTS), each timed, to say which
    part costs what. With `workers` > 1, the comparison is the bare graph of that many
    rollout workers against the bare graph of one (`_bench_workers`). With `compose`,
    every graph timed is composed as `curla train --compose` runs it (`launch.COMPOSED`).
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
        launch.set_compose(params, compose)
        if workers > 1:
            return _bench_workers(params, tmp, steps, warmup, pin, track, traffic, workers)
        # The recorder counts too: the timed graphs with a bag (`--train`) run it.
        labels = [launch.RECORDER[0]] + [label for label, _ in launch.graph_processes(params)]
        plan = launch.cpu_plan(labels) if pin else {}
        if train or parts:
            return _bench_train(params, tmp, steps, warmup, plan, track, traffic, parts,
                                rounds)
        inproc_a = _inprocess(steps // 2, weights, track, traffic)
        graph_rate = _time_graph(params, tmp / 'graph', steps, warmup, plan)
        inproc_b = _inprocess(steps - steps // 2, weights, track, traffic)
    inproc = statistics.harmonic_mean([inproc_a, inproc_b])
    return {
        'steps': steps, 'track': track, 'traffic': traffic,
        'graph_steps_per_s': round(graph_rate, 1), 'inprocess_steps_per_s': round(inproc, 1),
        'ratio': round(graph_rate / inproc, 3), 'target_ratio': 0.8, 'compose': compose,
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
    mean = statistics.harmonic_mean
    if len(bares) == 2:
        return [rate / mean(bares) for rate in rates]
    if len(bares) != len(rates) + 1:
        raise ValueError(f'{len(rates)} timed rates need {len(rates) + 1} bare runs around '
                         f'them (or 2), got {len(bares)}')
    return [rate / mean([a, b]) for rate, a, b in zip(rates, bares, bares[1:], strict=False)]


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
    bare_rate = statistics.harmonic_mean(bares)
    result = {
        'steps': steps, 'track': track, 'traffic': traffic,
        # with the ladder, training is its top rung (every part on)
        'train_steps_per_s': round(float(statistics.median(rates[-1:] if parts else rates)), 1),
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


WORKERS_TARGETS = {2: 1.5}
"""The issue's target speedup by workers (2 workers on this 2-core machine)."""


def worker_status_topics(workers: int) -> list[str]:
    """Each worker's /vehicle/status (under /w<k> with several; the root with one)."""
    return [topics.scoped(topics.STATUS, topics.worker_namespace(k, workers))
            for k in range(workers)]


def workers_speedup(aggregate: float, ones: Sequence[float]) -> float:
    """The workers' aggregate rate over one worker's, timed before and after it."""
    return ratios_to_bare([aggregate], ones)[0]


def learning_off_horizon(steps: int, warmup: int) -> int:
    """A PPO horizon no worker's stream fills in a timed run: the agent never updates.

    A worker runs at most the warm-up and the timed steps (with one worker; fewer with
    more) and what the graph steps before the probe sees it or after it stops; this
    doubles that, and allocates ~300 bytes a transition and worker.
    """
    return 2 * (int(steps) + int(warmup)) + 10_000


def _workers_variant(params: dict, workers: int, horizon: int) -> dict:
    """The bare graph of `workers` rollout workers: training episodes, learning off.

    Not every episode an evaluation as `_train_variant`'s bare graph: over the graph
    evaluation runs on worker 0 only (an evaluation-only run leaves the others idle).
    So every worker trains (the curriculum of `bench_graph`: stage 2 from the first
    episode, no evaluation rounds) and the agent's `horizon` is never reached: it samples
    and stores transitions as in training, and never updates. No bag, no files.
    """
    import copy

    out = copy.deepcopy(params)
    launch.set_workers(out, workers)
    launch.set_bag(out, None)
    launch.node_params(out, 'curla_trainer').update(evaluate_episodes=0, eval_every=0,
                                                    run_dir='')
    launch.node_params(out, 'curla_agent').update(horizon=int(horizon), mode='train',
                                                  checkpoint_dir='', tensorboard_dir='')
    return out


def _bench_workers(params: dict, tmp: Path, steps: int, warmup: int, pin: bool, track: str,
                   traffic: int, workers: int) -> dict:
    """One worker - `workers` workers - one worker, the bare graph each (no learning)."""
    horizon = learning_off_horizon(steps, warmup)
    variants = {n: _workers_variant(params, n, horizon) for n in (1, workers)}
    plans = {n: launch.cpu_plan([label for label, _ in launch.graph_processes(v)]) if pin
             else {} for n, v in variants.items()}
    ones = [sum(_time_rates(variants[1], tmp / 'one_0', steps // 2, warmup, plans[1]))]
    rates = _time_rates(variants[workers], tmp / f'workers_{workers}', steps, warmup,
                        plans[workers])
    ones.append(sum(_time_rates(variants[1], tmp / 'one_1', steps - steps // 2, warmup,
                                plans[1])))
    one = statistics.harmonic_mean(ones)
    result = {
        'steps': steps, 'track': track, 'traffic': traffic, 'workers': workers,
        'workers_steps_per_s': round(sum(rates), 1),
        'one_worker_steps_per_s': round(one, 1),
        'workers_speedup': round(workers_speedup(sum(rates), ones), 3),
        'compose': launch.run_compose(params),
    }
    if workers in WORKERS_TARGETS:
        result['target_workers_speedup'] = WORKERS_TARGETS[workers]
    result.update({
        'per_worker_steps_per_s': [round(r, 1) for r in rates],
        'one_worker_runs_steps_per_s': [round(r, 1) for r in ones],
        'agent_horizon': horizon,
        'cpu_plan': {node: sorted(cpus) for node, cpus in plans[workers].items()},
        'one_worker_cpu_plan': {node: sorted(cpus) for node, cpus in plans[1].items()},
    })
    return result


def _time_graph(params: dict, tmp: Path, steps: int, warmup: int, plan: dict) -> float:
    """Start the graph's nodes on `params`, count /vehicle/status after `warmup`; steps/s."""
    return sum(_time_rates(params, tmp, steps, warmup, plan))


def _time_rates(params: dict, tmp: Path, steps: int, warmup: int, plan: dict) -> list[float]:
    """Each worker's steps/s while the graph of `params` runs `steps` steps in all.

    Its processes are started as `curla train` starts them (`launch.graph_processes`,
    `graph_params`, each worker's under its namespace); every worker's status is counted,
    the clock starting once each has sent `warmup`.
    """
    tmp.mkdir(parents=True, exist_ok=True)
    params_file = launch.write_params(launch.graph_params(params), tmp)
    procs = []
    for label, module in launch.graph_processes(params):
        node, namespace = launch.process_node(label)
        procs.append(NodeProcess(label, launch.node_argv(module, node, params_file, namespace),
                                 str(tmp / f'{label}.log'), cpus=plan.get(label)))
    # The probe counting steps is a fifth process: it shares the CPUs of the nodes
    # without their own, so that it never preempts the encoder either.
    own_cpus = os.sched_getaffinity(0)
    if plan:
        os.sched_setaffinity(0, next(cpus for label, cpus in plan.items()
                                     if 'curla_trainer' in launch.process_nodes(label)))
    try:
        status = worker_status_topics(launch.run_workers(params))
        with status_probe('curla_graph_bench', status) as (executor, count):
            def tails() -> dict[str, str]:
                return {p.name: (tmp / f'{p.name}.log').read_text()[-800:] for p in procs}

            if not spin_until(executor, lambda: min(count) >= warmup, 120.0):
                raise RuntimeError(f'the graph did not reach {warmup} steps on every worker '
                                   f'in 120 s (it has {count}): {tails()}')
            start, t0 = list(count), time.perf_counter()
            while sum(count) < sum(start) + steps:
                seen = sum(count)
                if not spin_until(executor, lambda seen=seen: sum(count) > seen, 30.0):
                    raise RuntimeError(f'the graph stalled after {seen - sum(start)} timed '
                                       f'steps (none for 30 s): {tails()}')
            elapsed = time.perf_counter() - t0
            return [(now - then) / elapsed for now, then in zip(count, start, strict=True)]
    finally:
        stop_all(procs)
        os.sched_setaffinity(0, own_cpus)


@contextlib.contextmanager
def status_probe(name: str, status: Sequence[str] = (topics.STATUS,)):
    """A node in this process counting statuses: yields (executor, [count per topic]).

    How the benchmarks (graph bench, bench/soak.py) measure the lockstep rate from outside
    the graph: one status per step, on each of `status` (every worker's, with several).
    """
    rclpy.init()
    probe = rclpy.create_node(name)
    count = [0] * len(status)
    for i, topic in enumerate(status):
        lean_subscription(probe, JointState, topic,
                          lambda _, i=i: count.__setitem__(i, count[i] + 1))
    executor = make_executor()
    executor.add_node(probe)
    try:
        yield executor, count
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
