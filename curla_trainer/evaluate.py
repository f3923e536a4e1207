"""`curla eval` / `curla drive`: which agent, with which parameters, and what it did.

An agent is named on the command line as `pretrained` (the policy the project ships) or
a run directory (runs/NAME: its params.yaml and checkpoints/agent.pt, or `--checkpoint`
FILE). `resolve_agent` turns that into the policy file, the parameters to run it with
and the curriculum agent whose reward scores it. `eval_params` sets the evaluation's
track, traffic, laps and action on those parameters; the in-process evaluation
(`evaluate`) and the graph (`curla drive`) both run from them, so they drive the same
episodes. `summarize` gives the figures both print.
"""

import copy
import hashlib
import json
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from curla_sim.track import DEFAULT_TRACK
from curla_trainer import launch
from curla_trainer.curriculum import EVAL_ACTIONS
from curla_trainer.episode import EpisodeRecord
from curla_trainer.errors import ConfigError

PRETRAINED = 'pretrained'
ACTIONS = EVAL_ACTIONS
"""Evaluation actions: E[clip(a)] (ours, the default) or clip(mean) (the paper's greedy)."""


def pretrained_path() -> Path:
    """The shipped policy file."""
    from curla_agent.online import PRETRAINED_POLICY

    return PRETRAINED_POLICY


@dataclass(frozen=True)
class AgentSource:
    """A resolved `--agent`: the file to act with and the parameters to run it with."""

    label: str
    """What the user named (pretrained, runs/NAME)."""
    policy_file: Path
    """A training checkpoint or a shipped policy file."""
    params: dict
    """The params-file mapping the agent was trained with (nodes -> ros__parameters)."""
    agent: str
    """The curriculum agent (sca, onefold, curla): whose reward scores the episodes."""


def resolve_agent(spec: str, checkpoint: str | None = None) -> AgentSource:
    """`pretrained` or a run directory (+ an optional checkpoint file) as an AgentSource."""
    if spec == PRETRAINED:
        path = Path(checkpoint) if checkpoint else pretrained_path()
        if not path.is_file():
            raise ConfigError(f'no policy file at {path}' + (
                '' if checkpoint else ': this install ships none; give --agent runs/NAME'))
        from curla_agent.online import read_policy
        from curla_sim.types import Control

        policy = read_policy(path)
        info = dict(policy.get('info', {}))
        params = launch.load_yaml(launch.DEFAULT_PARAMS)
        encoder = launch.node_params(params, 'curla_encoder')
        if info.get('encoder_target'):
            encoder['target'] = info['encoder_target']
        if Control.brakes(policy['config'].get('action_low', (-1.0, 0.0))):
            # curla.yaml's sim ignores a brake: a policy that brakes must be driven with one
            launch.node_params(params, 'curla_sim')['use_brake'] = True
        return AgentSource(PRETRAINED, path, params, str(info.get('agent', 'curla')))
    run = Path(spec)
    if not run.is_dir():
        raise ConfigError(f"--agent {spec}: not 'pretrained' and not a run directory")
    if not (run / 'params.yaml').is_file():
        raise ConfigError(f'--agent {spec}: {run / "params.yaml"} is missing; is it a '
                          'directory that `curla train` wrote?')
    params = launch.load_yaml(run / 'params.yaml')
    path = Path(checkpoint) if checkpoint else run / 'checkpoints' / 'agent.pt'
    if not path.is_file():
        raise ConfigError(f'no checkpoint at {path}' + (
            '' if checkpoint else ' (a run checkpoints every checkpoint_every episodes; '
                                  'give --checkpoint FILE for another one)'))
    agent = launch.node_params(params, 'curla_trainer').get('agent', 'curla')
    return AgentSource(str(run), path, params, agent)


def eval_params(source: AgentSource, episodes: int, track: str | None = None,
                traffic: int = 0, action: str = 'expected', seed: int = 0, laps: float = 3.0,
                max_episode_steps: int = 0) -> dict:
    """The agent's parameters set up to evaluate it: track, traffic, rules, the policy."""
    if action not in ACTIONS:
        raise ConfigError(f'--action {action!r}: valid: {", ".join(ACTIONS)}')
    from curla_sim.track import get_track

    params = copy.deepcopy(source.params)
    trainer = launch.node_params(params, 'curla_trainer')
    track = track or trainer.get('track', DEFAULT_TRACK)
    get_track(track)  # a bad name or file fails here, before any node starts
    trainer.update(agent=source.agent, track=track, traffic=int(traffic), laps=float(laps),
                   max_episode_steps=int(max_episode_steps), evaluate_episodes=int(episodes),
                   seed=int(seed), resume=False, eval_actions=[action])
    launch.node_params(params, 'curla_sim')['track'] = track
    agent = launch.node_params(params, 'curla_agent')
    agent.update(mode='eval', policy_file=str(Path(source.policy_file).resolve()),
                 eval_expected_action=action == 'expected', load_on_start=False,
                 checkpoint_dir='', tensorboard_dir='')
    return params


def encoder_sha256(params: dict) -> str:
    """SHA-256 of the encoder weights these parameters load (policies depend on them)."""
    from curla_agent.vae.weights_io import shipped_path

    enc = launch.node_params(params, 'curla_encoder')
    path = Path(enc.get('weights') or shipped_path(enc.get('target', 'segmentation')))
    return hashlib.sha256(path.read_bytes()).hexdigest()


def load_agent(params: dict):
    """The OnlineAgent that `eval_params` describes (its policy file, evaluation action)."""
    from curla_agent.online import AgentMode, OnlineAgent

    agent = launch.node_params(params, 'curla_agent')
    return OnlineAgent.from_file(agent['policy_file'], AgentMode.EVAL,
                                 eval_expected_action=bool(agent['eval_expected_action']))


def encoder_warning(source: AgentSource, params: dict, agent) -> str | None:
    """A warning when the policy was trained on other encoder weights than these."""
    trained = agent.policy_info.get('encoder_sha256')
    if trained and trained != encoder_sha256(params):
        return (f'{source.policy_file} was trained on other encoder weights than the ones '
                'loaded now; its latents differ, and so may its driving')
    return None


def evaluate(source: AgentSource, episodes: int, track: str | None = None, traffic: int = 0,
             action: str = 'expected', seed: int = 0, laps: float = 3.0,
             max_episode_steps: int = 0,
             echo: Callable[[str], None] | None = print,
             observe=None) -> list[EpisodeRecord]:
    """Run `episodes` deterministic episodes from the lap start, in-process; their records.

    `observe(world, result, action)` sees every state acted on (`run_episode`).
    """
    from curla_trainer.inprocess import build_loop, run_episode
    from curla_trainer.trainer import progress_line

    params = eval_params(source, episodes, track, traffic, action, seed, laps,
                         max_episode_steps)
    agent = load_agent(params)
    warning = encoder_warning(source, params, agent)
    if warning and echo:
        echo(f'warning: {warning}')
    loop = build_loop(params, agent=agent)
    schedule = loop.core.curriculum
    records = []
    try:
        while not loop.core.finished:
            t0 = time.perf_counter()
            record, states = run_episode(loop.world, loop.encoder, loop.agent, loop.core,
                                         observe=observe)
            records.append(record)
            if echo:
                echo(progress_line(record, schedule, states, time.perf_counter() - t0))
    finally:
        loop.close()
    return records


def summarize(records: list[EpisodeRecord], **context) -> dict:
    """The evaluation's figures: per-episode rows, means and termination counts."""
    if not records:
        raise ConfigError('no episodes to summarize')

    def mean(name: str) -> float:
        return sum(getattr(r, name) for r in records) / len(records)

    return {
        **context,
        'n_episodes': len(records),
        'laps_mean': mean('laps'),
        'laps_min': min(r.laps for r in records),
        'avg_speed_kmh_mean': mean('avg_speed_kmh'),
        'collisions_per_km_mean': mean('collisions_per_km'),
        'episode_return_mean': mean('episode_return'),
        'steps_total': sum(r.steps for r in records),
        'termination_counts': dict(Counter(r.termination.value for r in records)),
        'episodes': [r.as_row() for r in records],
    }


def summary_text(summary: dict) -> str:
    """The closing lines both commands print."""
    counts = ', '.join(f'{k} {v}' for k, v in sorted(summary['termination_counts'].items()))
    return (f'{summary["n_episodes"]} episodes: laps {summary["laps_mean"]:.3f} mean '
            f'(min {summary["laps_min"]:.3f}), {summary["avg_speed_kmh_mean"]:.1f} km/h, '
            f'{summary["collisions_per_km_mean"]:.3f} collisions/km; ended by {counts}')


def write_summary(summary: dict, path: Path) -> Path:
    """The summary as JSON at `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, indent=2) + '\n')
    return path
