"""`curla train`: resolve one run's parameters and run the graph's nodes as processes.

The one YAML (`curla_trainer/config/curla.yaml`, also read by ros_ws's launch file) gives
every node's parameters; a preset and the command line override the trainer's, a PPO
preset (ppo.yaml, `--ppo`) the agent's; the resolved file is written to
runs/NAME/params.yaml and every node starts with `--params-file` on it, so a run's
parameters are on disk next to its results.

The four lockstep nodes always run; a run with a bag also runs the recorder node, a
process of its own. A recorder that dies does not stop the run: it is started again on
its own (a new file of the same bag), at most `max_restarts` times, and after that the run
goes on without recording; each is logged and listed in runs/NAME/restarts.json.

Workers (the trainer's `workers` > 1): every worker runs a sim and an encoder of its own,
worker k's under the namespace /w<k> (`topics.worker_namespace`; their topics and the
sim's reset service go there), one agent acts for all of them and one trainer runs the
curriculum. A params file's `curla_sim` key does not reach a node named /w1/curla_sim, so
the file the nodes read also has each worker's sections under its namespaced keys
(`graph_params`). Their processes and logs are named curla_sim.w1 and so on. The one
recorder records every worker's topics (its `workers`, set like the agent's).

Remote workers (the trainer's `remote_workers`, `curla train --remote-workers 1,2`): the
launcher starts no process of theirs; it writes the file such a worker reads
(runs/NAME/worker_w1.yaml, `worker_params`) and prints the `curla worker` command that
starts it on the other host (`worker_command`, `run_worker`), on the run's ROS domain.
The trainer waits for them before the first episode, and one that disappears mid-run is
lost to the run, not a dead node of the graph (docs/workers.md).

Composition (`curla train --compose`, the trainer section's `compose`): fewer processes,
the same nodes. Each worker's sim and encoder run in one process (`curla_worker`, with
several workers `curla_worker.w1` and so on) and the agent with the trainer in another
(`curla_learner`), each on one executor (`curla_trainer.ros.composed`); the recorder stays
a process of its own. A dead composed process is a dead node as any other: the graph is
started again from the last checkpoint.
"""

import contextlib
import copy
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import yaml

from curla_trainer.errors import ConfigError
from curla_trainer.trainer import STATE_FILE, TRAINER_PARAMS

CONFIG_DIR = Path(__file__).resolve().parent / 'config'
DEFAULT_PARAMS = CONFIG_DIR / 'curla.yaml'
PRESETS = CONFIG_DIR / 'presets.yaml'
PPO_PRESETS = CONFIG_DIR / 'ppo.yaml'

# (node name, module): started in this order, stopped in reverse.
NODES = (
    ('curla_sim', 'curla_sim.ros.sim_node'),
    ('curla_encoder', 'curla_agent.ros.encoder_node'),
    ('curla_agent', 'curla_agent.ros.agent_node'),
    ('curla_trainer', 'curla_trainer.ros.trainer_node'),
)

RECORDER = ('curla_recorder', 'curla_trainer.ros.recorder_node')
"""The bag recorder's (node name, module): started first when the run has a bag."""

RECORDING_PARAMS = ('camera_every_train', 'camera_every_eval', 'record_chase',
                    'bag_continue')
"""The recorder's parameters that presets and older params files set in the trainer's
section (before the recorder was a node of its own); `resolve` moves them to it."""


WORKER_NODES = ('curla_sim', 'curla_encoder')
"""The nodes every rollout worker runs one of (under its namespace with several workers)."""

COMPOSED_MODULE = 'curla_trainer.ros.composed'
"""The module of a process that holds several nodes (`compose`)."""
COMPOSED = {'curla_worker': WORKER_NODES, 'curla_learner': ('curla_agent', 'curla_trainer')}
"""With `compose`: the process names (labels before a worker's suffix) that hold several
nodes, and their nodes, in the order they are created."""

# Nodes that get a CPU of their own when there are enough, most critical first. Only one
# node computes at a time in lockstep, but the others' message handling (status, reward,
# the sim's other topics) runs while the encoder encodes; on two cores the kernel used to
# put that work on the encoder's core and preempt it (README, "CPU pinning"). The recorder
# is not on the lockstep path: it shares the rest too (on the encoder's CPU, measured in
# turn with shared and unpinned, it had the lowest training rate; bench/README.md).
DEDICATED_CPU_ORDER = ('curla_encoder', 'curla_sim', 'curla_agent')


def process_label(node: str, namespace: str = '') -> str:
    """The name of a node's process and log: the node's, and its worker's ('curla_sim.w1')."""
    return f'{node}.{namespace.strip("/")}' if namespace.strip('/') else node


def process_node(label: str) -> tuple[str, str]:
    """(node name, namespace) of a process label: ('curla_sim', '/w1'), ('curla_agent', '')."""
    node, _, worker = label.partition('.')
    return node, f'/{worker}' if worker else ''


def process_nodes(label: str) -> tuple[str, ...]:
    """The nodes a process runs: ('curla_sim',), or a composed one's ('curla_sim', ...)."""
    name, _ = process_node(label)
    return COMPOSED.get(name, (name,))


def cpu_plan(names: Sequence[str], cpus: Sequence[int] | None = None) -> dict[str, set[int]]:
    """CPU affinity per process: dedicated CPUs in DEDICATED_CPU_ORDER, the rest shared.

    `names` are process labels (`process_label`: 'curla_sim', or 'curla_sim.w1' with
    several workers). The CPUs are handed out tier by tier, a tier being every process of
    one node of DEDICATED_CPU_ORDER (with N workers the N encoders, then the N sims, then
    the one agent), each tier whole or not at all, and the first tier that does not fit
    ends it: the workers stay alike, and no later node gets a CPU of its own while the
    earlier ones share. At least one CPU stays shared by the processes without their own.
    So with one worker and 2 CPUs the encoder gets one and the other three share the
    other; with 2 workers, 3 CPUs give each encoder one, 5 each sim too, 6 the agent too;
    with 2 workers and 2 CPUs no tier fits and everything shares (an empty plan, as
    with 1 CPU). A composed process (`process_nodes`) is of the tier of its first node
    there: with one worker and 2 CPUs, curla_worker (the encoder's) gets one and
    curla_learner shares the other with the recorder.
    """
    cpus = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    if len(cpus) < 2:
        return {}
    dedicated = []
    for node in DEDICATED_CPU_ORDER:
        tier = [name for name in names
                if node in process_nodes(name) and name not in dedicated]
        if len(dedicated) + len(tier) > len(cpus) - 1:
            break
        dedicated += tier
    if not dedicated:
        return {}
    plan = {name: {cpus[-1 - i]} for i, name in enumerate(dedicated)}
    shared = set(cpus[:len(cpus) - len(dedicated)])
    plan.update({name: shared for name in names if name not in plan})
    return plan


def run_workers(params: dict) -> int:
    """The run's rollout workers (the trainer's `workers`, 1 when unset)."""
    return int(params.get('curla_trainer', {}).get('ros__parameters', {}).get('workers', 1))


def run_remote_workers(params: dict) -> frozenset[int]:
    """The run's workers that run on other hosts (the trainer's `remote_workers`)."""
    from curla_sim.ros.topics import parse_workers

    text = params.get('curla_trainer', {}).get('ros__parameters', {}).get('remote_workers', '')
    try:
        return parse_workers(text, 'remote_workers')
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def check_remote_workers(remote, workers: int) -> frozenset[int]:
    """`remote` (worker numbers) as a run of `workers` can have them; ConfigError if not.

    Worker 0 stays with the launcher: it runs every evaluation round, and a lost worker 0
    would hold them all.
    """
    remote = frozenset(int(k) for k in remote)
    if remote and workers < 2:
        raise ConfigError(f'remote workers {sorted(remote)} need --workers 2 or more '
                          f'(this run has {workers})')
    bad = sorted(k for k in remote if not 1 <= k < workers)
    if bad:
        raise ConfigError(f'remote workers {bad} out of range: give workers 1 to {workers - 1} '
                          '(worker 0 runs the evaluations and stays with the trainer)')
    return remote


def set_remote_workers(params: dict, remote) -> None:
    """Run workers `remote` (numbers) on other hosts: the launcher starts none of theirs."""
    remote = check_remote_workers(remote, run_workers(params))
    node_params(params, 'curla_trainer')['remote_workers'] = ','.join(map(str, sorted(remote)))


def run_compose(params: dict) -> bool:
    """Whether the run composes its nodes into fewer processes (the trainer's `compose`)."""
    return bool(params.get('curla_trainer', {}).get('ros__parameters', {}).get('compose'))


def set_compose(params: dict, compose: bool) -> None:
    """Compose the run's nodes (`COMPOSED`), or not; kept in the file, so a resumed run too."""
    node_params(params, 'curla_trainer')['compose'] = bool(compose)


def graph_processes(params: dict) -> list[tuple[str, str]]:
    """(process label, module) of every process the launcher runs: recorder (a bag), NODES.

    With several workers every worker's sim and encoder, worker by worker, labelled with
    their worker (`process_label`), then the agent and the trainer; a remote worker's
    (`run_remote_workers`) run on its host, not here. With `compose` each worker's pair is
    one process and the agent and trainer another (`COMPOSED`); the trainer's is last.
    """
    from curla_sim.ros.topics import worker_namespace

    recorder = params.get(RECORDER[0], {}).get('ros__parameters', {})
    processes = [RECORDER] if recorder.get('bag_dir') else []
    workers, compose = run_workers(params), run_compose(params)
    remote = check_remote_workers(run_remote_workers(params), workers)
    for k in range(workers):
        if k not in remote:
            processes += worker_processes(worker_namespace(k, workers), compose)
    if compose:
        return processes + [('curla_learner', COMPOSED_MODULE)]
    return processes + [(node, module) for node, module in NODES if node not in WORKER_NODES]


def worker_processes(namespace: str, compose: bool = False) -> list[tuple[str, str]]:
    """(process label, module) of one worker's nodes (WORKER_NODES) under `namespace`.

    With `compose` one process, curla_worker, holds both.
    """
    if compose:
        return [(process_label('curla_worker', namespace), COMPOSED_MODULE)]
    return [(process_label(node, namespace), module) for node, module in NODES
            if node in WORKER_NODES]


def graph_params(params: dict) -> dict:
    """`params` as the nodes read them: with several workers, namespaced sections too.

    Each worker's sim and encoder get the `curla_sim` and `curla_encoder` sections under
    their fully qualified names (/w1/curla_sim), which is what a params file must use
    for a node in a namespace; namespaced keys already there (a resumed run's) are redone.
    """
    from curla_sim.ros.topics import worker_namespace

    params = {key: value for key, value in copy.deepcopy(params).items()
              if not key.startswith('/')}
    workers = run_workers(params)
    if workers > 1:
        for k in range(workers):
            for node in WORKER_NODES:
                params[f'{worker_namespace(k, workers)}/{node}'] = copy.deepcopy(
                    params.get(node, {'ros__parameters': {}}))
    return params


def worker_params(params: dict, namespace: str) -> dict:
    """The params file one worker's nodes read: WORKER_NODES' sections under `namespace`.

    From a run's graph params (its namespaced sections, `graph_params`) or from a plain
    file such as the shipped one (its `curla_sim` and `curla_encoder` sections); the sim
    gets the trainer's track when its section has none, as `resolve` does.
    """
    out = {}
    for node in WORKER_NODES:
        section = params.get(f'{namespace}/{node}', params.get(node, {'ros__parameters': {}}))
        out[f'{namespace}/{node}'] = copy.deepcopy(section)
    track = params.get('curla_trainer', {}).get('ros__parameters', {}).get('track')
    sim = node_params(out, f'{namespace}/curla_sim')
    if track and 'track' not in sim:
        sim['track'] = track
    return out


def worker_file(run_dir: Path, namespace: str) -> Path:
    """Where `curla train` writes a remote worker's params file: runs/NAME/worker_w1.yaml."""
    return Path(run_dir) / f'worker_{namespace.strip("/")}.yaml'


def set_bag(params: dict, bag_dir, continue_bag: bool = False) -> None:
    """Record the run into `bag_dir` (None or '': no bag); `continue_bag`: add a file to it.

    The recorder writes it; the trainer waits for the recorder when it is set.
    """
    bag = str(bag_dir) if bag_dir else ''
    node_params(params, 'curla_trainer')['bag_dir'] = bag
    node_params(params, RECORDER[0]).update(bag_dir=bag, bag_continue=bool(bag and continue_bag))


def check_bag_free(params: dict) -> None:
    """Refuse a new bag in a directory that holds something (the recorder would fail)."""
    recorder = params.get(RECORDER[0], {}).get('ros__parameters', {})
    bag = Path(recorder.get('bag_dir') or '')
    if (recorder.get('bag_dir') and not recorder.get('bag_continue') and bag.is_dir()
            and any(bag.iterdir())):
        raise ConfigError(f'bag directory {bag} exists and is not empty; choose a new '
                          'directory (--bags-dir) or another run name')


def load_yaml(path: str | os.PathLike) -> dict:
    """A YAML mapping from `path`, with a clear error when it is missing or malformed."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f'{path}: no such file') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{path}: not valid YAML ({exc})') from None
    if not isinstance(data, dict):
        raise ConfigError(f'{path}: expected a mapping of node names')
    return data


def node_params(params: dict, node: str) -> dict:
    """The ros__parameters mapping of `node` (created when missing)."""
    return params.setdefault(node, {}).setdefault('ros__parameters', {})


def ppo_presets() -> dict[str, dict]:
    """The PPO presets of ppo.yaml (name -> curla_agent overrides)."""
    presets = load_yaml(PPO_PRESETS)
    for name, preset in presets.items():
        if not isinstance(preset or {}, dict):
            raise ConfigError(f'{PPO_PRESETS}: preset {name!r} must be a mapping')
        presets[name] = preset or {}
    return presets


def apply_ppo(params: dict, name: str) -> None:
    """Set the agent's parameters of PPO preset `name`."""
    presets = ppo_presets()
    if name not in presets:
        raise ConfigError(f'unknown PPO preset {name!r}; valid: {", ".join(presets)}')
    node_params(params, 'curla_agent').update(presets[name])


def resolve(base: dict, preset: str | None, overrides: dict, run_dir: Path,
            bag_dir: Path | None, resume: bool, ppo: str | None = None) -> dict:
    """Base YAML + presets + command-line overrides + the run's paths, as a params file.

    `preset` overrides the trainer's parameters (presets.yaml), `ppo` the agent's
    (ppo.yaml).
    """
    params = copy.deepcopy(base)
    trainer = node_params(params, 'curla_trainer')
    recorder = node_params(params, RECORDER[0])
    if preset:
        presets = load_yaml(PRESETS)
        if preset not in presets:
            raise ConfigError(f'unknown preset {preset!r}; valid: {", ".join(presets)}')
        trainer.update(presets[preset] or {})
    unknown = set(overrides) - set(trainer) - set(TRAINER_PARAMS)
    if unknown:
        raise ConfigError(f'unknown trainer parameters {sorted(unknown)}')
    trainer.update({k: v for k, v in overrides.items() if v is not None})
    recorder.update({k: trainer.pop(k) for k in RECORDING_PARAMS if k in trainer})
    trainer.update(run_dir=str(run_dir), resume=bool(resume))
    if ppo:
        apply_ppo(params, ppo)
    set_bag(params, bag_dir)
    for name in ('laps', 'switch_fraction', 'traffic_share'):
        trainer[name] = float(trainer.get(name, TRAINER_PARAMS[name]))
    node_params(params, 'curla_sim')['track'] = trainer['track']
    agent = node_params(params, 'curla_agent')
    agent.update(checkpoint_dir=str(run_dir / 'checkpoints'),
                 tensorboard_dir=str(run_dir / 'tb' / 'agent'), load_on_start=bool(resume))
    # The run's seed seeds the agent too (weights, sampling, minibatches), unless the
    # params file sets the agent's own; a seed given on the command line always does.
    if overrides.get('seed') is not None or 'seed' not in agent:
        agent['seed'] = int(trainer['seed'])
    set_workers(params, int(trainer.get('workers', 1)))
    check_timeouts(params)
    return params


def check_timeouts(params: dict) -> None:
    """Refuse an agent hold that outlasts the trainer's stall watchdog (several workers).

    A worker the agent holds for an update sends nothing while held, so with
    `hold_timeout_s` >= `stall_timeout_s` a silent (dead, lost) worker's wait would end
    the held worker's episode as stalled before the update gave up on the silent one.
    """
    if run_workers(params) < 2:
        return
    from curla_agent.ros.agent_node import AgentNodeParams
    from curla_trainer.ros.trainer_node import TrainerNodeParams

    hold = float(node_params(params, 'curla_agent').get(
        'hold_timeout_s', AgentNodeParams.hold_timeout_s))
    stall = float(node_params(params, 'curla_trainer').get(
        'stall_timeout_s', TrainerNodeParams.stall_timeout_s))
    if hold >= stall:
        raise ConfigError(
            f"the agent's hold_timeout_s ({hold:g} s) must be below the trainer's "
            f'stall_timeout_s ({stall:g} s): a worker held for an update sends nothing, and '
            'the trainer would end its episode as stalled while the agent still waits')


def set_workers(params: dict, workers: int) -> None:
    """Run `workers` rollout workers: the agent acts and the recorder records for each.

    With one, a node without a `workers` key keeps its own default (the file unchanged).
    """
    workers = int(workers)
    for node in ('curla_trainer', 'curla_agent', RECORDER[0]):
        section = node_params(params, node)
        if workers > 1 or 'workers' in section:
            section['workers'] = workers


def budget_text(trainer: dict) -> str:
    """'200000 steps (switch at 85714, eval every 10 episodes)' for the start-up line."""
    every = (f'{trainer["eval_every_steps"]} steps' if trainer.get('eval_every_steps')
             else f'{trainer["eval_every"]} episodes')
    if trainer.get('total_steps'):
        switch = trainer.get('switch_step') or round(
            float(trainer['switch_fraction']) * trainer['total_steps'])
        return f'{trainer["total_steps"]} steps (switch at step {switch}, eval every {every})'
    return (f'{trainer["train_episodes"]} episodes (switch at {trainer["switch_episode"]}, '
            f'eval every {every})')


def write_params(params: dict, run_dir: Path) -> Path:
    """Write the resolved parameters to runs/NAME/params.yaml (what every node reads)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / 'params.yaml'
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def node_argv(module: str, node: str, params_file: Path, namespace: str = '') -> list[str]:
    """Argv of one node: this venv's python, its module, the params file, its name.

    With a `namespace` (a worker's, '/w1') the node is started in it. A composed process
    (`node` a key of COMPOSED) gets its nodes' names instead, each node keeping its own.
    """
    from curla_sim.ros.common import python_module_command

    argv = python_module_command(module, params_file=params_file)
    if node in COMPOSED:
        at = argv.index('--ros-args')
        argv[at:at] = COMPOSED[node]
    else:
        argv += ['-r', f'__node:={node}']
    return argv + (['-r', f'__ns:={namespace}'] if namespace else [])


def progress_filter(line: str) -> bool:
    """The node log lines `curla train` shows: episodes, the end, errors and warnings.

    And what the trainer says of remote workers (waited for, lost, back).
    """
    return ('episode' in line or 'run finished' in line or 'ERROR' in line or 'WARN' in line
            or 'remote worker' in line)


class Stop(Exception):
    """A stop signal (SIGTERM, SIGHUP) arrived: stop the graph as Ctrl-C does."""

    def __init__(self, signum: int):
        super().__init__(f'signal {signum}')
        self.signum = signum


STOP_SIGNALS = ('SIGTERM', 'SIGHUP')


def _raise_stop(signum, _frame):
    raise Stop(signum)


@contextlib.contextmanager
def stop_signals():
    """While inside, SIGTERM and SIGHUP raise `Stop` in the main thread, SIGINT Ctrl-C's.

    SIGINT raises KeyboardInterrupt. Its handler is set too: a process started in the
    background of a shell inherits SIGINT ignored, and Python then installs none, so a
    supervisor's or a test's SIGINT would do nothing (seen: `curla worker` under a
    backgrounded test run).
    """
    import signal

    previous = {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    for name in STOP_SIGNALS:
        sig = getattr(signal, name)
        previous[sig] = signal.signal(sig, _raise_stop)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def private_domain():
    """A ROS_DOMAIN_ID for one run: the user's when set, else one no other run holds.

    `domain_coordinator` (what ROS's own test tooling uses) reserves an id in 1-100 by
    binding a local port for as long as the run lasts, so two runs started side by side
    on this machine never share a domain. A domain the user sets is reserved the same way
    while the run lasts (when no other run holds it), so a coordinated run never picks it.
    """
    explicit = os.environ.get('ROS_DOMAIN_ID')
    if explicit:
        with _reserve(int(explicit)):
            yield explicit, True
        return
    from domain_coordinator import domain_id

    with domain_id() as domain:
        yield str(domain), False


@contextlib.contextmanager
def _reserve(domain: int):
    """Hold domain_coordinator's port for `domain` if it is free (no listening: bind only)."""
    import socket

    from domain_coordinator.impl import PORT_BASE

    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.bind(('', PORT_BASE + domain))
    except OSError:
        pass  # another run holds it, or it is out of the coordinator's range
    try:
        yield
    finally:
        sock.close()


def discovery_range() -> str:
    """The nodes' ROS_AUTOMATIC_DISCOVERY_RANGE: the user's, else LOCALHOST (this host only).

    A worker on another host needs SUBNET (or ROS_STATIC_PEERS) on both hosts.
    """
    return os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


def node_env(domain: str) -> dict[str, str]:
    """The environment every node process gets on top of ours: domain, discovery, output."""
    return {'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range(), 'PYTHONUNBUFFERED': '1',
            'ROS_DOMAIN_ID': domain}


def graph_nodes(domain: str, wait_s: float = 1.5) -> list[str]:
    """Fully qualified names of the nodes on `domain` after `wait_s` of discovery.

    '/curla_sim', '/w1/curla_sim', ...: a probe process's view.
    """
    import subprocess

    from curla_sim.ros.common import python_module_command

    argv = python_module_command('curla_sim.ros.probe') + [str(wait_s)]
    env = {**os.environ, **node_env(domain)}
    out = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=60)
    return [line.strip() for line in out.stdout.splitlines() if line.strip()]


def node_fqns(label: str) -> list[str]:
    """The fully qualified names of a process's nodes: 'curla_sim.w1' -> ['/w1/curla_sim']."""
    _, namespace = process_node(label)
    return [f'{namespace}/{node}' for node in process_nodes(label)]


def check_graph_free(domain: str, labels) -> None:
    """Refuse to start nodes (process `labels`) whose names a node on `domain` already has.

    Fully qualified names: a remote worker already up (/w1/curla_sim) is no obstacle to the
    run's own /w0/curla_sim, but a second run, or a second worker /w1, is.
    """
    ours = {fqn for label in labels for fqn in node_fqns(label)}
    taken = sorted(set(graph_nodes(domain)) & ours)
    if taken:
        raise ConfigError(
            f'ROS domain {domain} already has nodes named {", ".join(taken)} (another run?); '
            'unset ROS_DOMAIN_ID to get a private domain, or choose another one')


def worker_command(namespace: str, params_file: Path, domain: str) -> str:
    """The shell command that starts worker `namespace` of a run on `domain` elsewhere."""
    import shlex

    env = {'ROS_DOMAIN_ID': domain, 'ROS_AUTOMATIC_DISCOVERY_RANGE': discovery_range()}
    if os.environ.get('ROS_STATIC_PEERS'):
        env['ROS_STATIC_PEERS'] = os.environ['ROS_STATIC_PEERS']
    return ' '.join([*(f'{k}={shlex.quote(v)}' for k, v in env.items()), 'curla', 'worker',
                     '--namespace', namespace, '--params', shlex.quote(str(params_file))])


def announce_remote_workers(params: dict, run_dir: Path, domain: str) -> None:
    """Write each remote worker's params file to the run directory; print its command."""
    from curla_sim.ros.topics import worker_namespace

    remote = run_remote_workers(params)
    if not remote:
        return
    graph = graph_params(params)
    lines = []
    for k in sorted(remote):
        namespace = worker_namespace(k, run_workers(params))
        path = worker_file(run_dir, namespace)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(worker_params(graph, namespace), sort_keys=False))
        lines.append(f'  {worker_command(namespace, path, domain)}')
    note = ''
    if discovery_range() == 'LOCALHOST' and not os.environ.get('ROS_STATIC_PEERS'):
        note = ('\n  (this run discovers nodes on this host only; for another host start the '
                'run and the worker with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, or '
                'ROS_STATIC_PEERS=<the other host>, on both: docs/workers.md)')
    print(f'curla train: remote worker{"s" if len(remote) > 1 else ""} '
          f'{", ".join(map(str, sorted(remote)))} run elsewhere; copy the params file to '
          'that host and start each with:\n' + '\n'.join(lines) + note, flush=True)


def worker_namespace_of(text: str) -> str:
    """A `curla worker --namespace` value checked: '/w<k>' with k >= 1; ConfigError if not."""
    import re

    match = re.fullmatch(r'/?w(\d+)/?', str(text).strip())
    if not match:
        raise ConfigError(f'--namespace {text!r}: give a worker namespace /w<k> (/w1, /w2, '
                          '...), the one `curla train` printed')
    k = int(match.group(1))
    if k == 0:
        raise ConfigError('--namespace /w0: worker 0 runs the evaluations and starts with '
                          '`curla train`; remote workers are /w1 and up')
    return f'/w{k}'


def run_worker(namespace: str, params: dict, out_dir: Path, poll: float = 0.5,
               pin: bool = True, compose: bool = False) -> int:
    """`curla worker`: run one worker's nodes here, in the foreground, until a stop signal.

    The same modules, argv (`node_argv`) and labels (`process_label`) as the launcher's
    local workers, on the domain of ROS_DOMAIN_ID (required: the run's). Nothing is
    restarted: a node that dies stops the other (exit 1), so the worker leaves the run
    as one and the trainer goes on without it. SIGINT, SIGTERM, SIGHUP stop both nodes
    and return 128 + the signal. With `compose` both nodes run in one process.
    """
    import signal

    from curla_sim.ros.procs import NodeProcess, stop_all
    from curla_sim.track import get_track

    domain = os.environ.get('ROS_DOMAIN_ID', '').strip()
    if not domain.isdigit():
        raise ConfigError("set ROS_DOMAIN_ID to the run's domain (the one in the command "
                          '`curla train` printed)' + (f'; got {domain!r}' if domain else ''))
    k = int(namespace.strip('/')[1:])
    workers = params.get('curla_trainer', {}).get('ros__parameters', {}).get('workers')
    if workers is not None and k >= int(workers):
        raise ConfigError(f'--namespace {namespace}: the params file is of a run of {workers} '
                          f'workers (/w1 to /w{int(workers) - 1})')
    own = worker_params(params, namespace)
    sim = own[f'{namespace}/curla_sim']['ros__parameters']
    try:
        get_track(sim['track']) if sim.get('track') else None
    except Exception as exc:  # a track file the run names but this host lacks
        raise ConfigError(f'track {sim["track"]!r}: {exc}') from None
    weights = own[f'{namespace}/curla_encoder']['ros__parameters'].get('weights')
    if weights and not Path(weights).exists():
        raise ConfigError(f'encoder weights {weights}: no such file on this host (copy them, '
                          "or set weights: '' for the shipped ones)")
    out_dir.mkdir(parents=True, exist_ok=True)
    params_file = write_params(own, out_dir)
    processes = worker_processes(namespace, compose)
    plan = cpu_plan([label for label, _ in processes]) if pin else {}
    procs = []
    try:
        with stop_signals():
            check_graph_free(domain, [label for label, _ in processes])
            for label, module in processes:
                node, ns = process_node(label)
                procs.append(NodeProcess(label, node_argv(module, node, params_file, ns),
                                         str(out_dir / f'{label}.log'), node_env(domain),
                                         cpus=plan.get(label)))
            print(f'curla worker: {namespace} on ROS domain {domain} (discovery '
                  f'{discovery_range()}): sim and encoder started, logs in {out_dir}; '
                  'Ctrl-C stops them', flush=True)
            while all(p.alive() for p in procs):
                time.sleep(poll)
            dead = next(p for p in procs if not p.alive())
            lines = '\n  '.join(dead.last_lines())
            print(f'curla worker: node {dead.name} exited ({dead.proc.returncode}); stopping '
                  f'the worker (not restarted); last lines of {dead.log_path}:\n  {lines}',
                  file=sys.stderr)
            return 1
    except KeyboardInterrupt:
        print(f'curla worker: interrupted; {namespace} stopped', file=sys.stderr)
        return 128 + signal.SIGINT
    except Stop as stop:
        print(f'curla worker: {signal.Signals(stop.signum).name}; {namespace} stopped',
              file=sys.stderr)
        return 128 + stop.signum
    finally:
        stop_all(procs)


def restart_params(params: dict) -> dict:
    """The parameters that continue a run from its last checkpoint after a node died."""
    params = copy.deepcopy(params)
    trainer = node_params(params, 'curla_trainer')
    trainer['resume'] = True
    set_bag(params, trainer.get('bag_dir'), continue_bag=True)
    node_params(params, 'curla_agent')['load_on_start'] = True
    return params


def run_graph(params: dict, run_dir: Path, poll: float = 0.5, echo=progress_filter,
              pin: bool = True, max_restarts: int = 3) -> int:
    """Start the nodes and wait for the trainer to finish; survive dying nodes and signals.

    A node that dies is noticed within `poll` s; the graph is then stopped and started
    again from the last checkpoint (`--resume` semantics: metrics.csv rows after it are
    dropped and redone, the bag goes on in a new file), at most `max_restarts` times.
    SIGINT, SIGTERM and SIGHUP stop every node (SIGINT, SIGTERM, SIGKILL) and return
    128 + the signal. The run gets a private ROS domain unless ROS_DOMAIN_ID is set.
    `pin` gives the nodes CPU affinities from `cpu_plan`.
    """
    import signal

    restarts: list[dict] = []
    try:
        with stop_signals(), private_domain() as (domain, _):
            check_graph_free(domain, [label for label, _ in graph_processes(params)])
            check_bag_free(params)
            announce_remote_workers(params, run_dir, domain)
            recorder = RecorderRestarts(run_dir, restarts, max_restarts)
            while True:
                died = _run_once(params, run_dir, domain, poll, echo, pin, recorder)
                if died is None:
                    return 0
                if isinstance(died, int):
                    return died
                restarts.append(died)
                _write_restarts(run_dir, restarts)
                graph_restarts = [r for r in restarts if r['node'] != RECORDER[0]]
                checkpoint = (run_dir / STATE_FILE).exists()
                lines = '\n  '.join(died['last_lines'])
                print(f'curla train: node {died["node"]} exited ({died["code"]}); last lines '
                      f'of {died["log"]}:\n  {lines}', file=sys.stderr)
                if len(graph_restarts) > max_restarts or not checkpoint:
                    why = ('no checkpoint to restart from yet' if not checkpoint
                           else f'it died {len(graph_restarts)} times (at most '
                                f'{max_restarts} restarts)')
                    print(f'curla train: giving up: {why}', file=sys.stderr)
                    return 1
                print(f'curla train: restart {len(graph_restarts)} of at most {max_restarts}, '
                      'from the last checkpoint', file=sys.stderr)
                params = restart_params(params)
    except KeyboardInterrupt:
        print('curla train: interrupted; the nodes are stopped', file=sys.stderr)
        return 128 + signal.SIGINT
    except Stop as stop:
        print(f'curla train: {signal.Signals(stop.signum).name}; the nodes are stopped',
              file=sys.stderr)
        return 128 + stop.signum


RESTARTS = 'restarts.json'
"""The run's list of node deaths and what was done about each, in its run directory."""


def _write_restarts(run_dir: Path, restarts: list[dict]) -> None:
    import json

    from curla_sim.files import atomic_write_text

    # Atomic: the trainer node reads it while the run goes on (recorder_restarts).
    atomic_write_text(run_dir / RESTARTS, json.dumps(restarts, indent=2) + '\n')


def recorder_restarts(run_dir: Path) -> int:
    """How many times this run's recorder was started again (0 without a restarts file)."""
    import json

    try:
        restarts = json.loads((Path(run_dir) / RESTARTS).read_text())
    except FileNotFoundError:
        return 0
    return sum(r.get('node') == RECORDER[0] and r.get('action') == 'restarted'
               for r in restarts)


class RecorderRestarts:
    """What to do when the recorder dies: start it again, at most `limit` times in a run."""

    def __init__(self, run_dir: Path, restarts: list[dict], limit: int):
        self.run_dir, self.restarts, self.limit = run_dir, restarts, limit
        self.count = 0

    def died(self, proc) -> bool:
        """Log the death (stderr, restarts.json); True to start the recorder again."""
        self.count += 1
        again = self.count <= self.limit
        lines = '\n  '.join(proc.last_lines())
        action = (f'recorder restart {self.count} of at most {self.limit} (a new file of '
                  'the same bag; it misses the rest of the episode under way, and the next '
                  'episode waits for it)' if again else
                  f'the recorder died {self.count} times: the run goes on WITHOUT recording '
                  'its bag')
        print(f'curla train: node {proc.name} exited ({proc.proc.returncode}); last lines '
              f'of {proc.log_path}:\n  {lines}\ncurla train: {action}', file=sys.stderr)
        self.restarts.append({'node': proc.name, 'code': proc.proc.returncode,
                              'log': proc.log_path, 'time': time.time(),
                              'last_lines': proc.last_lines(),
                              'action': 'restarted' if again else 'recording stopped'})
        _write_restarts(self.run_dir, self.restarts)
        return again


def _run_once(params: dict, run_dir: Path, domain: str, poll: float, echo,
              pin: bool, recorder_restarts: RecorderRestarts) -> int | dict | None:
    """One start of the graph: None when the run finished, an exit code, or a dead node.

    A dead recorder is handled here (started again, or left out), not as a dead node.
    """
    from curla_sim.ros.procs import NodeProcess, stop_all

    run_dir.mkdir(parents=True, exist_ok=True)
    logs = run_dir / 'logs'
    logs.mkdir(exist_ok=True)
    params_file = write_params(graph_params(params), run_dir)
    env = node_env(domain)
    processes = graph_processes(params)
    plan = cpu_plan([node for node, _ in processes]) if pin else {}

    def start(label: str, module: str, **overrides) -> NodeProcess:
        node, namespace = process_node(label)
        argv = node_argv(module, node, params_file, namespace) + [
            arg for name, value in overrides.items() for arg in ('-p', f'{name}:={value}')]
        return NodeProcess(label, argv, str(logs / f'{label}.log'), env,
                           echo=echo if 'curla_trainer' in process_nodes(label) else None,
                           cpus=plan.get(label))

    procs = []
    try:
        for node, module in processes:
            procs.append(start(node, module))
        trainer = procs[-1]
        while True:
            dead = [p for p in procs if not p.alive()]
            for proc in [p for p in dead if p.name == RECORDER[0]]:
                procs.remove(proc)
                proc.close()
                dead.remove(proc)
                if recorder_restarts.died(proc):
                    # A bag it had begun goes on in a new file; else it starts the bag anew.
                    begun = (Path(node_params(params, RECORDER[0])['bag_dir'])
                             / 'metadata.yaml').exists()
                    procs.insert(0, start(*RECORDER, bag_continue=str(begun).lower()))
            if dead:
                break
            time.sleep(poll)
        if dead == [trainer] and trainer.proc.returncode == 0:
            return None
        proc = dead[0]
        code = proc.proc.returncode
        return {'node': proc.name, 'code': code, 'log': proc.log_path,
                'time': time.time(), 'last_lines': proc.last_lines()}
    finally:
        stop_all(procs)
