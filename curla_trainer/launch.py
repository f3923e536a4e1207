"""`curla train`: resolve one run's parameters and run the four nodes as processes.

The one YAML (`curla_trainer/config/curla.yaml`, also read by ros_ws's launch file) gives
every node's parameters; a preset and the command line override the trainer's; the
resolved file is written to runs/NAME/params.yaml and every node starts with
`--params-file` on it, so a run's parameters are on disk next to its results.
"""

import copy
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import yaml

from curla_trainer.errors import ConfigError
from curla_trainer.trainer import TRAINER_PARAMS

CONFIG_DIR = Path(__file__).resolve().parent / 'config'
DEFAULT_PARAMS = CONFIG_DIR / 'curla.yaml'
PRESETS = CONFIG_DIR / 'presets.yaml'

# (node name, module): started in this order, stopped in reverse.
NODES = (
    ('curla_sim', 'curla_sim.ros.sim_node'),
    ('curla_encoder', 'curla_agent.ros.encoder_node'),
    ('curla_agent', 'curla_agent.ros.agent_node'),
    ('curla_trainer', 'curla_trainer.ros.trainer_node'),
)


# Nodes that get a CPU of their own when there are enough, most critical first. Only one
# node computes at a time in lockstep, but the others' message handling (status, reward,
# the sim's other topics) runs while the encoder encodes; on two cores the kernel used to
# put that work on the encoder's core and preempt it (5.6 ms per frame instead of 4.3 ms).
DEDICATED_CPU_ORDER = ('curla_encoder', 'curla_sim', 'curla_agent')


def cpu_plan(names: Sequence[str], cpus: Sequence[int] | None = None) -> dict[str, set[int]]:
    """CPU affinity per node: dedicated CPUs in DEDICATED_CPU_ORDER, the rest shared.

    At least one CPU stays shared by the nodes without their own, so with 2 CPUs the
    encoder gets one and the other three share the other. With 1 CPU nothing is pinned
    (an empty plan).
    """
    cpus = sorted(os.sched_getaffinity(0) if cpus is None else cpus)
    if len(cpus) < 2:
        return {}
    dedicated = [n for n in DEDICATED_CPU_ORDER if n in names][:len(cpus) - 1]
    plan = {name: {cpus[-1 - i]} for i, name in enumerate(dedicated)}
    shared = set(cpus[:len(cpus) - len(dedicated)])
    plan.update({name: shared for name in names if name not in plan})
    return plan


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


def resolve(base: dict, preset: str | None, overrides: dict, run_dir: Path,
            bag_dir: Path | None, resume: bool) -> dict:
    """Base YAML + preset + command-line overrides + the run's paths, as a params file."""
    params = copy.deepcopy(base)
    trainer = node_params(params, 'curla_trainer')
    if preset:
        presets = load_yaml(PRESETS)
        if preset not in presets:
            raise ConfigError(f'unknown preset {preset!r}; valid: {", ".join(presets)}')
        trainer.update(presets[preset] or {})
    unknown = set(overrides) - set(trainer) - set(TRAINER_PARAMS)
    if unknown:
        raise ConfigError(f'unknown trainer parameters {sorted(unknown)}')
    trainer.update({k: v for k, v in overrides.items() if v is not None})
    trainer.update(run_dir=str(run_dir), bag_dir=str(bag_dir) if bag_dir else '',
                   resume=bool(resume))
    for name in ('laps', 'switch_fraction'):
        trainer[name] = float(trainer.get(name, TRAINER_PARAMS[name]))
    node_params(params, 'curla_sim')['track'] = trainer['track']
    agent = node_params(params, 'curla_agent')
    agent.update(checkpoint_dir=str(run_dir / 'checkpoints'),
                 tensorboard_dir=str(run_dir / 'tb' / 'agent'), load_on_start=bool(resume))
    # The run's seed seeds the agent too (weights, sampling, minibatches), unless the
    # params file sets the agent's own; a seed given on the command line always does.
    if overrides.get('seed') is not None or 'seed' not in agent:
        agent['seed'] = int(trainer['seed'])
    return params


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


def node_argv(module: str, node: str, params_file: Path) -> list[str]:
    """Argv of one node: this venv's python, its module, the params file, its name."""
    from curla_sim.ros.common import python_module_command

    return python_module_command(module, params_file=params_file) + ['-r', f'__node:={node}']


def progress_filter(line: str) -> bool:
    """The node log lines `curla train` shows: episodes, the end, errors and warnings."""
    return 'episode' in line or 'run finished' in line or 'ERROR' in line or 'WARN' in line


def run_graph(params: dict, run_dir: Path, poll: float = 0.5, echo=progress_filter,
              pin: bool = True) -> int:
    """Start the nodes, wait for the trainer to finish (or a node to die, or Ctrl-C).

    `pin` gives the nodes CPU affinities from `cpu_plan`.
    """
    from curla_sim.ros.procs import NodeProcess, stop_all

    run_dir.mkdir(parents=True, exist_ok=True)
    logs = run_dir / 'logs'
    logs.mkdir(exist_ok=True)
    params_file = write_params(params, run_dir)
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': os.environ.get(
        'ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'), 'PYTHONUNBUFFERED': '1'}
    plan = cpu_plan([node for node, _ in NODES]) if pin else {}
    procs = []
    try:
        for node, module in NODES:
            procs.append(NodeProcess(
                node, node_argv(module, node, params_file), str(logs / f'{node}.log'), env,
                echo=echo if node == 'curla_trainer' else None, cpus=plan.get(node)))
        trainer = procs[-1]
        while trainer.alive():
            for proc in procs[:-1]:
                if not proc.alive():
                    print(f'curla train: node {proc.name} exited ({proc.proc.returncode}); '
                          f'see {proc.log_path}', file=sys.stderr)
                    return 1
            time.sleep(poll)
        code = trainer.proc.returncode
        if code != 0:
            print(f'curla train: the trainer exited with {code}; see {trainer.log_path}',
                  file=sys.stderr)
        return code
    except KeyboardInterrupt:
        print('curla train: interrupted; stopping the nodes', file=sys.stderr)
        return 130
    finally:
        stop_all(procs)
