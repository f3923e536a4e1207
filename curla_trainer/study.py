"""The study: SCA, One-Fold CL and CuRLA over seeds, beside the paper's figures 6-9.

Protocol (`curla study run`, `study_params`): every run trains in-process for the same
budget of environment steps (`total_steps`), switches the curriculum at the paper's point
(1500/3500 of the budget), evaluates every 10 training episodes as the paper does, each
round with both evaluation actions (the paper's greedy clip(mean), then our E[clip(a)], on
the same seed), and ends with a final evaluation of its last checkpoint (`FINAL_PARTS`: 5
episodes each on the training lap empty and with 20 cars, on `oval` and on `chicane` with
E[clip(a)], and on the empty training lap with clip(mean)). An arm (`arms.yaml`) changes
the agent's and trainer's parameters for all three agents; `paper` changes nothing.

Layout: `DIR/<arm>/<agent>/seed<N>/` holds `metrics.csv`, `config.json`, `params.yaml`
and `final_eval.json`; `curla study report DIR` reads those files alone (`load_study`).

Per-seed figures (`seed_figures`; T = the run's training steps, the largest `total_steps`
of its metrics.csv; "the last 10 %" = rows whose `total_steps` >= 0.9 T):

- `train_laps`, `train_kmh`: mean laps and mean average speed of the training episodes
  that end in the last 10 % of the training steps;
- `eval_laps_<action>`, `eval_kmh_<action>`: the same means over the evaluation episodes
  of that action evaluated in the last 10 % of the training steps; when no round fell in
  that window (a round follows every 10th training episode, and late episodes can be
  9,000 steps long), the episodes of the run's last round;
- `traffic_collisions_per_km`: collisions / km pooled over the stage-2 (traffic) training
  episodes: their summed collision events over their summed distance (floored at 1 m);
- `traffic_contact_share`: their summed `contact_steps` over their summed states
  (steps + 1): the share of traffic states in contact;
- `steps_to_lap_<action>`: `total_steps` of the first evaluation row of that action with
  laps >= 1 (None if never); `hours_to_lap_<action>`: that row's `wall_time_s` minus the
  run's first row's, in hours (a resumed run's includes the time it was stopped);
- `final_<part>_laps`, `final_<part>_kmh` (and `final_lap_traffic_cpk`, collisions per km):
  the final evaluation's per-part means over its episodes (`final_eval.json`).

Over seeds (`summarize_values`): the mean, a 95 % percentile-bootstrap interval of the
mean (10,000 resamples of the seeds with replacement, RNG seed `BOOTSTRAP_SEED`, so the
table is the same every time), the interquartile mean at >= 5 seeds (the mean of the
middle values after dropping floor(n / 4) at each end, as scipy's trim_mean(x, 0.25)),
and every seed's value. A seed whose figure is None (no full lap yet) is left out of the
statistics and counted.

The paper's numbers (`PAPER`) are read off its EMA-0.999 curves after 3,500 episodes;
ours are windowed means of a step budget, so they compare in kind, not to the decimal.
"""

import json
import math
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from curla_sim.track import DEFAULT_TRACK
from curla_trainer.curriculum import AGENTS, PAPER_SWITCH_FRACTION
from curla_trainer.episode import EpisodeRecord
from curla_trainer.errors import ConfigError, CurlaTrainerError
from curla_trainer.metrics import METRICS_FILE
from curla_trainer.trainer import STATE_FILE, saved_curriculum

AGENT_ORDER = ('sca', 'onefold', 'curla')
"""Table and legend order: the paper's baseline, then One-Fold CL, then CuRLA."""
AGENT_TITLES = {'sca': 'SCA', 'onefold': 'One-Fold CL', 'curla': 'CuRLA'}
AGENT_COLOURS = {'sca': 'tab:blue', 'onefold': 'tab:orange', 'curla': 'tab:green'}
STUDY_EVAL_ACTIONS = ('mean', 'expected')
"""Every evaluation round: the paper's greedy clip(mean), then E[clip(a)], same seed."""
EVAL_EVERY = 10
"""Training episodes between evaluation rounds (paper: "once every 10 episodes")."""
LAST_FRACTION = 0.1
"""The window of the end-of-run figures: the last 10 % of the training steps."""
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 20_240_613
CI_LEVEL = 0.95
IQM_MIN_SEEDS = 5
ARMS_FILE = Path(__file__).resolve().parent / 'config' / 'arms.yaml'
FILES = (METRICS_FILE, 'config.json', 'params.yaml', 'final_eval.json')
"""What a seed directory of the study holds (no bags, no checkpoints)."""
FINAL_EVAL_FILE = 'final_eval.json'

PAPER = {
    'sca': {'train_laps': 1.5, 'eval_laps_mean': 0.3, 'train_kmh': 14.0, 'eval_kmh_mean': 4.0},
    'onefold': {'train_laps': 1.25, 'eval_laps_mean': 0.25, 'train_kmh': 20.0,
                'eval_kmh_mean': 5.0},
    'curla': {'train_laps': 1.5, 'eval_laps_mean': 0.3, 'train_kmh': 22.0,
              'eval_kmh_mean': 6.0},
}
"""The paper's end-of-training figures per agent (CuRLA paper, section "Experimental Study
and Result Analysis", subsection "Metrics and Result Analysis"; values approximate, as the
text gives them). Its evaluation acts greedily: our `mean` action."""
PAPER_SOURCES = {
    'train_laps': 'figure 6 (training: distance travelled), EMA 0.999',
    'train_kmh': 'figure 7 (training: average speed), EMA 0.999',
    'eval_laps_mean': 'figure 8 (evaluation: distance travelled), EMA 0.999',
    'eval_kmh_mean': 'figure 9 (evaluation: average speed), EMA 0.999',
}

# Settings the study fixes: an arm may not change them (the same protocol for every arm).
PROTOCOL_KEYS = frozenset({
    'agent', 'seed', 'total_steps', 'switch_step', 'switch_fraction', 'switch_episode',
    'train_episodes', 'eval_every', 'eval_every_steps', 'eval_episodes', 'eval_actions',
    'evaluate_episodes', 'max_episode_steps', 'track', 'traffic', 'run_dir', 'bag_dir',
    'resume', 'checkpoint_dir', 'tensorboard_dir', 'load_on_start', 'policy_file', 'mode',
})
ARM_NODES = ('curla_sim', 'curla_agent', 'curla_trainer')
ARM_PPO = 'ppo'
"""An arm's key naming a PPO preset of ppo.yaml (`curla train --ppo`), applied first."""


class StudyError(CurlaTrainerError):
    """A study directory or run cannot be read or continued."""


# -- arms and parameters -----------------------------------------------------------------


def load_arms(path: str | os.PathLike | None = None) -> dict[str, dict]:
    """The arms of `arms.yaml` (name -> {node: overrides, 'ppo': preset}), checked."""
    from curla_trainer.launch import load_yaml, ppo_presets

    path = Path(path or ARMS_FILE)
    arms = load_yaml(path)
    presets = None
    for name, arm in arms.items():
        arm = arm or {}
        if not isinstance(arm, dict):
            raise ConfigError(f'{path}: arm {name!r} must be a mapping of node names')
        for node, overrides in arm.items():
            if node == ARM_PPO:
                presets = presets or ppo_presets()
                if overrides not in presets:
                    raise ConfigError(f'{path}: arm {name!r} names PPO preset {overrides!r}; '
                                      f'valid: {", ".join(presets)}')
                continue
            if node not in ARM_NODES:
                raise ConfigError(f'{path}: arm {name!r} overrides {node!r}; an arm may '
                                  f'override {", ".join(ARM_NODES)} and name a {ARM_PPO} '
                                  'preset')
            if not isinstance(overrides, dict):
                raise ConfigError(f'{path}: arm {name!r}, {node}: expected a mapping')
            fixed = sorted(set(overrides) & PROTOCOL_KEYS)
            if fixed:
                raise ConfigError(f'{path}: arm {name!r} sets {fixed} of {node}; the study '
                                  'fixes those for every arm')
        arms[name] = arm
    return arms


def apply_arm(params: dict, arm: dict) -> None:
    """Write an arm of `load_arms` into a params mapping: its PPO preset, then its overrides."""
    from curla_trainer import launch

    if arm.get(ARM_PPO):
        launch.apply_ppo(params, arm[ARM_PPO])
    for node, overrides in arm.items():
        if node != ARM_PPO:
            launch.node_params(params, node).update(overrides)


def run_name(arm: str, agent: str, seed: int) -> str:
    """The run directory's name: study-<arm>-<agent>-s<seed>."""
    return f'study-{arm}-{agent}-s{seed}'


def seed_dir(out: str | os.PathLike, arm: str, agent: str, seed: int) -> Path:
    """Where a run's files go in the study tree: OUT/<arm>/<agent>/seed<N>."""
    return Path(out) / arm / agent / f'seed{seed}'


def study_params(agent: str, seed: int, total_steps: int, run_dir: Path, arm: str = 'paper',
                 arms_file: str | os.PathLike | None = None, eval_every: int = EVAL_EVERY,
                 max_episode_steps: int = 0, resume: bool = False) -> dict:
    """The resolved params file of one study run: curla.yaml + the arm + the protocol."""
    from curla_trainer import launch

    if agent not in AGENTS:
        raise ConfigError(f'unknown agent {agent!r}; valid: {", ".join(AGENT_ORDER)}')
    if total_steps < 1:
        raise ConfigError(f'--total-steps must be >= 1, got {total_steps}')
    arms = load_arms(arms_file)
    if arm not in arms:
        raise ConfigError(f'unknown arm {arm!r}; {arms_file or ARMS_FILE} has '
                          f'{", ".join(arms)}')
    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    apply_arm(base, arms[arm])
    overrides = {
        'agent': agent, 'seed': int(seed), 'total_steps': int(total_steps), 'switch_step': 0,
        'switch_fraction': PAPER_SWITCH_FRACTION, 'eval_every': int(eval_every),
        'eval_every_steps': 0, 'eval_episodes': 1, 'eval_actions': list(STUDY_EVAL_ACTIONS),
        'max_episode_steps': int(max_episode_steps), 'evaluate_episodes': 0,
    }
    return launch.resolve(base, None, overrides, run_dir, None, resume)


# Not part of what a run is: the resume flags and the paths (a runs dir given otherwise).
_RESUME_FLAGS = {'resume', 'load_on_start', 'run_dir', 'bag_dir', 'checkpoint_dir',
                 'tensorboard_dir'}


def resume_differences(saved: dict, fresh: dict) -> list[str]:
    """Parameters where a run's params.yaml and the study's params for it differ.

    The resume flags and paths do not count; the budget (`total_steps`) does not either:
    a run may be extended, as `curla train --resume` allows.
    """
    out = []
    for node in sorted(set(saved) | set(fresh)):
        a = (saved.get(node) or {}).get('ros__parameters', {})
        b = (fresh.get(node) or {}).get('ros__parameters', {})
        for key in sorted(set(a) | set(b)):
            if key in _RESUME_FLAGS or (node, key) == ('curla_trainer', 'total_steps'):
                continue
            va, vb = a.get(key), b.get(key)
            if isinstance(va, list | tuple) and isinstance(vb, list | tuple):
                va, vb = list(va), list(vb)
            if va != vb:
                out.append(f'{node}.{key}: {va!r} in the run, {vb!r} now')
    return out


# -- the final evaluation ----------------------------------------------------------------


@dataclass(frozen=True)
class FinalPart:
    """One block of the final evaluation."""

    name: str
    """Key in final_eval.json and in the table."""
    track: str | None
    """Track name; None = the run's training track."""
    traffic: bool
    """With the run's traffic (20 cars) or on the empty road."""
    action: str
    """Evaluation action."""
    title: str
    """Row label in the table."""


FINAL_PARTS = (
    FinalPart('lap_empty', None, False, 'expected', 'training lap, empty'),
    FinalPart('lap_traffic', None, True, 'expected', 'training lap, 20 cars'),
    FinalPart('oval', 'oval', False, 'expected', 'oval (held out)'),
    FinalPart('chicane', 'chicane', False, 'expected', 'chicane (held out)'),
    FinalPart('lap_empty_mean', None, False, 'mean', 'training lap, empty, clip(mean)'),
)


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def final_evaluation(run_dir: Path, episodes: int = 5, max_episode_steps: int = 0,
                     echo: Callable[[str], None] | None = print) -> dict:
    """Evaluate the run's last checkpoint on every FINAL_PARTS block; writes final_eval.json.

    Episode j of a block uses seed j (the same traffic for every run of the study); a block
    without traffic runs one episode (the seed would change nothing in it). The
    file is written after each block and a block already there for the same checkpoint
    (SHA-256), episodes and step cap is not run again, so an interrupted final evaluation
    resumes.
    """
    from curla_trainer import evaluate
    from curla_trainer.launch import node_params

    source = evaluate.resolve_agent(str(run_dir))
    trainer = node_params(source.params, 'curla_trainer')
    track = trainer.get('track', DEFAULT_TRACK)
    traffic = int(trainer.get('traffic', 20))
    head = {'run': str(run_dir), 'checkpoint': str(source.policy_file),
            'checkpoint_sha256': _sha256(Path(source.policy_file)),
            'episodes': int(episodes), 'max_episode_steps': int(max_episode_steps),
            'laps_to_finish': 3.0, 'seed': 0}
    path = run_dir / FINAL_EVAL_FILE
    done = {}
    if path.exists():
        old = json.loads(path.read_text())
        if all(old.get(k) == v for k, v in head.items() if k not in ('run', 'checkpoint')):
            done = old.get('parts', {})
    result = {**head, 'parts': {}}
    for part in FINAL_PARTS:
        if part.name in done:
            result['parts'][part.name] = done[part.name]
            if echo:
                echo(f'curla study: final evaluation {part.name}: done before, kept')
            continue
        part_track = part.track or track
        part_traffic = traffic if part.traffic else 0
        # The seed only places traffic and the policy acts deterministically: on an empty
        # track the 5 episodes would be one episode 5 times, so it runs once.
        count = episodes if part_traffic else 1
        if echo:
            echo(f'curla study: final evaluation {part.name}: {count} episode(s) on '
                 f'{part_track}, {part_traffic} cars, action {part.action}')
        records = evaluate.evaluate(source, count, part_track, part_traffic, part.action,
                                    seed=0, laps=3.0, max_episode_steps=max_episode_steps,
                                    echo=echo)
        summary = evaluate.summarize(records, part=part.name, track=part_track,
                                     traffic=part_traffic, action=part.action)
        result['parts'][part.name] = summary
        evaluate.write_summary(result, path)
        if echo:
            echo(f'curla study: {part.name}: {evaluate.summary_text(summary)}')
    evaluate.write_summary(result, path)
    return result


# -- one run ------------------------------------------------------------------------------


def run(agent: str, seed: int, total_steps: int, arm: str = 'paper',
        runs_dir: str | os.PathLike = 'runs', out: str | os.PathLike = 'docs/results/study',
        final_episodes: int = 5, eval_every: int = EVAL_EVERY, max_episode_steps: int = 0,
        final_max_steps: int = 0, arms_file: str | os.PathLike | None = None,
        echo: Callable[[str], None] = print) -> int:
    """`curla study run`: train (or resume) one run, evaluate it, copy its files to `out`.

    Returns 0 when the run is trained, evaluated and copied; the training's exit code
    (130 on Ctrl-C) when it stopped before the end (run the same command to resume).
    """
    from curla_trainer import launch
    from curla_trainer.inprocess import train

    run_dir = Path(runs_dir) / run_name(arm, agent, seed)
    saved_run = saved_curriculum(run_dir)
    resume = saved_run is not None
    params = study_params(agent, seed, total_steps, run_dir, arm, arms_file, eval_every,
                          max_episode_steps, resume)
    trainer = launch.node_params(params, 'curla_trainer')
    if resume:
        saved = launch.load_yaml(run_dir / 'params.yaml')
        differ = resume_differences(saved, params)
        if differ:
            raise StudyError(f'{run_dir} was started with other parameters ('
                             + '; '.join(differ) + '); give the same options, or move the '
                             'run away to start it again')
        state = saved_run.state
        echo(f'curla study: resuming {run_dir} from its last checkpoint ({STATE_FILE}: '
             f'{state.train_done} training episodes, {state.train_steps} steps)')
        old_budget = launch.node_params(saved, 'curla_trainer').get('total_steps')
        if old_budget != total_steps:
            echo(f'curla study: budget {old_budget} -> {total_steps} steps')
    else:
        stale = [p for p in (run_dir / METRICS_FILE, run_dir / 'tb', run_dir / 'checkpoints')
                 if p.exists()]
        if stale:
            # Stopped before its first checkpoint: nothing to resume, and metrics.csv
            # would otherwise get the redone episodes appended.
            echo(f'curla study: {run_dir} has no checkpoint yet; starting it over')
            for path in stale:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    launch.write_params(params, run_dir)
    config = {
        'agent': agent, 'arm': arm, 'seed': int(seed), 'run': run_dir.name,
        'arm_overrides': load_arms(arms_file)[arm], 'total_steps': int(total_steps),
        'switch_at_step': int(round(PAPER_SWITCH_FRACTION * total_steps)),
        'eval_every': int(eval_every), 'eval_actions': list(STUDY_EVAL_ACTIONS),
        'final_episodes': int(final_episodes), 'final_max_steps': int(final_max_steps),
        'resumed': resume, 'trainer': trainer,
        'agent_params': launch.node_params(params, 'curla_agent'),
    }
    (run_dir / 'config.json').write_text(json.dumps(config, indent=2) + '\n')
    echo(f'curla study: {agent} seed {seed} (arm {arm}) for {launch.budget_text(trainer)}, '
         f'evaluating with {" and ".join(STUDY_EVAL_ACTIONS)} -> {run_dir} (in-process)')
    code = train(params, run_dir, resume=resume, echo=echo)
    if code != 0:
        echo(f'curla study: stopped ({code}); the same command resumes {run_dir}')
        return code
    final_evaluation(run_dir, final_episodes, final_max_steps, echo=echo)
    dest = seed_dir(out, arm, agent, seed)
    dest.mkdir(parents=True, exist_ok=True)
    for name in FILES:
        shutil.copy2(run_dir / name, dest / name)
    echo(f'curla study: {", ".join(FILES)} -> {dest}')
    return 0


# -- reading a study tree -----------------------------------------------------------------


@dataclass
class SeedRun:
    """One seed's files in the study tree."""

    arm: str
    agent: str
    seed: int
    path: Path
    records: list[EpisodeRecord]
    config: dict = field(default_factory=dict)
    final: dict | None = None
    """final_eval.json, None when missing."""


def load_study(root: str | os.PathLike) -> list[SeedRun]:
    """Every DIR/<arm>/<agent>/seed<N>/metrics.csv of a study tree (sorted)."""
    from curla_trainer.metrics import read_records

    root = Path(root)
    if not root.is_dir():
        raise StudyError(f'{root}: no such directory')
    runs = []
    for metrics in sorted(root.glob('*/*/seed*/metrics.csv')):
        seed_path = metrics.parent
        agent, arm = seed_path.parent.name, seed_path.parent.parent.name
        try:
            seed = int(seed_path.name[len('seed'):])
        except ValueError:
            continue
        if agent not in AGENTS:
            continue
        config = {}
        if (seed_path / 'config.json').exists():
            config = json.loads((seed_path / 'config.json').read_text())
            if config.get('agent', agent) != agent:
                raise StudyError(f'{seed_path}: config.json trains {config["agent"]!r}, '
                                 f'the directory says {agent!r}')
        final = None
        if (seed_path / FINAL_EVAL_FILE).exists():
            final = json.loads((seed_path / FINAL_EVAL_FILE).read_text())
        runs.append(SeedRun(arm, agent, seed, seed_path, read_records(metrics), config,
                            final))
    if not runs:
        raise StudyError(f'{root}: no <arm>/<agent>/seed<N>/metrics.csv below it')
    return sorted(runs, key=lambda r: (r.arm, _agent_rank(r.agent), r.seed))


def _agent_rank(agent: str) -> int:
    return AGENT_ORDER.index(agent) if agent in AGENT_ORDER else len(AGENT_ORDER)


# -- per-seed figures ---------------------------------------------------------------------


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def seed_figures(run: SeedRun, actions: Sequence[str] = STUDY_EVAL_ACTIONS) -> dict:
    """The figures of one seed (see the module docstring); None where undefined."""
    records = run.records
    out: dict[str, float | None] = {}
    budget = max((r.total_steps for r in records), default=0)
    since = (1.0 - LAST_FRACTION) * budget
    train = [r for r in records if not r.evaluation]
    late = [r for r in train if r.total_steps >= since]
    out['train_laps'] = _mean([r.laps for r in late])
    out['train_kmh'] = _mean([r.avg_speed_kmh for r in late])
    for action in actions:
        evals = [r for r in records if r.evaluation and r.eval_action == action]
        late_eval = [r for r in evals if r.total_steps >= since]
        if evals and not late_eval:
            # No round in the window (rounds come every 10 training episodes, and late
            # episodes are long): the run's last round stands for its end.
            last = evals[-1].total_steps
            late_eval = [r for r in evals if r.total_steps == last]
        out[f'eval_laps_{action}'] = _mean([r.laps for r in late_eval])
        out[f'eval_kmh_{action}'] = _mean([r.avg_speed_kmh for r in late_eval])
        first = next((r for r in evals if r.laps >= 1.0), None)
        out[f'steps_to_lap_{action}'] = None if first is None else float(first.total_steps)
        out[f'hours_to_lap_{action}'] = (
            None if first is None or not records
            else (first.wall_time_s - records[0].wall_time_s) / 3600.0)
    traffic = [r for r in train if r.stage == 2 and r.traffic > 0]
    if traffic:
        km = max(sum(r.distance_m for r in traffic), 1.0) / 1000.0
        out['traffic_collisions_per_km'] = sum(r.collisions for r in traffic) / km
        out['traffic_contact_share'] = (sum(r.contact_steps for r in traffic)
                                        / sum(r.steps + 1 for r in traffic))
    else:
        out['traffic_collisions_per_km'] = out['traffic_contact_share'] = None
    parts = (run.final or {}).get('parts', {})
    for part in FINAL_PARTS:
        summary = parts.get(part.name)
        out[f'final_{part.name}_laps'] = summary['laps_mean'] if summary else None
        out[f'final_{part.name}_kmh'] = summary['avg_speed_kmh_mean'] if summary else None
        if part.traffic:
            out[f'final_{part.name}_cpk'] = (summary['collisions_per_km_mean'] if summary
                                              else None)
    out['training_steps'] = float(budget)
    return out


@dataclass(frozen=True)
class Figure:
    """One row of the table."""

    key: str
    title: str
    fmt: str


FIGURES = (
    Figure('eval_laps_mean', 'evaluation laps, clip(mean) (paper)', '.3f'),
    Figure('eval_laps_expected', 'evaluation laps, E[clip(a)]', '.3f'),
    Figure('eval_kmh_mean', 'evaluation km/h, clip(mean) (paper)', '.1f'),
    Figure('eval_kmh_expected', 'evaluation km/h, E[clip(a)]', '.1f'),
    Figure('train_laps', 'training laps', '.3f'),
    Figure('train_kmh', 'training km/h', '.1f'),
    Figure('traffic_collisions_per_km', 'collisions / km in traffic (stage 2, training)',
           '.2f'),
    Figure('traffic_contact_share', 'share of traffic states in contact', '.4f'),
    Figure('steps_to_lap_mean', 'steps to the first full evaluation lap, clip(mean)', '.0f'),
    Figure('steps_to_lap_expected', 'steps to the first full evaluation lap, E[clip(a)]',
           '.0f'),
    Figure('hours_to_lap_mean', 'wall hours to the first full evaluation lap, clip(mean)',
           '.2f'),
    Figure('hours_to_lap_expected', 'wall hours to the first full evaluation lap, '
           'E[clip(a)]', '.2f'),
    *(Figure(f'final_{p.name}_{what}', f'final: {p.title}: {label}', fmt)
      for p in FINAL_PARTS
      for what, label, fmt in (('laps', 'laps', '.3f'), ('kmh', 'km/h', '.1f'),
                               ('cpk', 'collisions / km', '.2f'))
      if what != 'cpk' or p.traffic),
    Figure('training_steps', 'training steps', '.0f'),
)


# -- statistics over seeds ----------------------------------------------------------------


def bootstrap_ci(values: Sequence[float], level: float = CI_LEVEL,
                 resamples: int = BOOTSTRAP_RESAMPLES,
                 seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean: resample the values with replacement.

    A fresh generator of `seed` per call, so every interval is reproducible on its own.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        raise StudyError('bootstrap_ci of no values')
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(resamples, v.size))].mean(axis=1)
    tail = 100.0 * (1.0 - level) / 2.0
    lo, hi = np.percentile(means, [tail, 100.0 - tail])
    return float(lo), float(hi)


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: drop floor(n / 4) values at each end, average the rest."""
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        raise StudyError('iqm of no values')
    cut = v.size // 4
    return float(v[cut:v.size - cut].mean())


@dataclass
class Stat:
    """One figure over seeds."""

    values: dict[int, float | None]
    """seed -> value (None: undefined for that seed, e.g. never a full lap)."""
    mean: float | None = None
    ci: tuple[float, float] | None = None
    iqm: float | None = None

    @property
    def n(self) -> int:
        """Seeds with a value."""
        return sum(v is not None for v in self.values.values())

    def as_dict(self) -> dict:
        """JSON-able."""
        return {'mean': self.mean, 'ci95': list(self.ci) if self.ci else None,
                'iqm': self.iqm, 'n': self.n,
                'seeds': {str(k): v for k, v in self.values.items()}}


def summarize_values(values: dict[int, float | None]) -> Stat:
    """Mean, bootstrap interval and (>= 5 seeds) IQM of the seeds that have a value."""
    have = [v for v in values.values() if v is not None and math.isfinite(v)]
    stat = Stat(dict(values))
    if have:
        stat.mean = float(np.mean(have))
        stat.ci = bootstrap_ci(have)
        if len(have) >= IQM_MIN_SEEDS:
            stat.iqm = iqm(have)
    return stat


def study_table(runs: Sequence[SeedRun]) -> dict[str, dict[str, dict[str, Stat]]]:
    """The table: arm -> agent -> figure key -> Stat over that arm's and agent's seeds."""
    grouped: dict[str, dict[str, list[SeedRun]]] = {}
    for r in runs:
        grouped.setdefault(r.arm, {}).setdefault(r.agent, []).append(r)
    table = {}
    for arm, agents in grouped.items():
        table[arm] = {}
        for agent in sorted(agents, key=_agent_rank):
            per_seed = {r.seed: seed_figures(r) for r in agents[agent]}
            table[arm][agent] = {
                f.key: summarize_values({s: figs.get(f.key) for s, figs in per_seed.items()})
                for f in FIGURES}
    return table


def table_json(table: dict) -> dict:
    """`study_table` as plain JSON (with the paper's figures)."""
    return {'paper': PAPER, 'paper_sources': PAPER_SOURCES,
            'arms': {arm: {agent: {k: s.as_dict() for k, s in figs.items()}
                           for agent, figs in agents.items()}
                     for arm, agents in table.items()}}


def _fmt(value: float | None, fmt: str) -> str:
    """`value` in `fmt`, '-' for None; a value that rounds to zero prints unsigned."""
    if value is None:
        return '-'
    text = format(value, fmt)
    return text[1:] if text.startswith('-') and float(text) == 0.0 else text


def _missing(key: str) -> str:
    """How a seed without the figure reads: no full lap yet is 'never', else '-'."""
    return 'never' if '_to_lap_' in key else '-'


def _cell(stat: Stat, fmt: str, missing: str = '-') -> str:
    """'0.31 [0.20, 0.40]', with 'k/n seeds' when some seeds have no value."""
    if stat.mean is None:
        return missing
    text = f'{_fmt(stat.mean, fmt)} [{_fmt(stat.ci[0], fmt)}, {_fmt(stat.ci[1], fmt)}]'
    if stat.n < len(stat.values):
        text += f' ({stat.n}/{len(stat.values)} seeds)'
    return text


SUMMARY_COLUMNS = (
    ('eval laps, clip(mean)', 'eval_laps_mean'),
    ('eval laps, E[clip(a)]', 'eval_laps_expected'),
    ('eval km/h, clip(mean)', 'eval_kmh_mean'),
    ('eval km/h, E[clip(a)]', 'eval_kmh_expected'),
    ('train laps', 'train_laps'),
    ('train km/h', 'train_kmh'),
    ('collisions / km, traffic', 'traffic_collisions_per_km'),
    ('share of traffic states in contact', 'traffic_contact_share'),
    ('steps to 1st eval lap, clip(mean)', 'steps_to_lap_mean'),
    ('steps to 1st eval lap, E[clip(a)]', 'steps_to_lap_expected'),
)
"""The compact table's columns (title, figure key); the paper's row beside each agent."""


def _figure(key: str) -> Figure:
    return next(f for f in FIGURES if f.key == key)


def markdown(table: dict) -> str:
    """The table as Markdown, per arm: a summary beside the paper, the final evaluation.

    Then every figure with its IQM and each seed's value.
    """
    lines = []
    for arm, agents in table.items():
        counts = ', '.join(f'{AGENT_TITLES.get(a, a)} {len(figs["train_laps"].values)}'
                           for a, figs in agents.items())
        lines += [f'### Arm `{arm}` (seeds: {counts})', '',
                  '| agent | ' + ' | '.join(t for t, _ in SUMMARY_COLUMNS) + ' |',
                  '|---' * (len(SUMMARY_COLUMNS) + 1) + '|']
        for agent, figs in agents.items():
            title = AGENT_TITLES.get(agent, agent)
            lines.append(f'| {title} | ' + ' | '.join(
                _cell(figs[k], _figure(k).fmt, _missing(k)) for _, k in SUMMARY_COLUMNS)
                + ' |')
            paper = PAPER.get(agent)
            if paper:
                lines.append(f'| {title}, paper | ' + ' | '.join(
                    f'{paper[k]:g}' if k in paper else '' for _, k in SUMMARY_COLUMNS)
                    + ' |')
        lines += ['', f'Final evaluation (arm `{arm}`): laps / km/h per block, '
                  f'mean [95 % CI] over seeds', '',
                  '| agent | ' + ' | '.join(p.title for p in FINAL_PARTS) + ' |',
                  '|---' * (len(FINAL_PARTS) + 1) + '|']
        for agent, figs in agents.items():
            cells = []
            for part in FINAL_PARTS:
                cell = (f'{_cell(figs[f"final_{part.name}_laps"], ".3f")} / '
                        f'{_cell(figs[f"final_{part.name}_kmh"], ".1f")}')
                if part.traffic:
                    cell += f' / {_cell(figs[f"final_{part.name}_cpk"], ".2f")} coll/km'
                cells.append(cell)
            lines.append(f'| {AGENT_TITLES.get(agent, agent)} | ' + ' | '.join(cells) + ' |')
        lines += ['', f'Every figure (arm `{arm}`) with the value of each seed', '',
                  '| figure | agent | paper | mean | 95 % CI | IQM | seeds |',
                  '|---|---|---|---|---|---|---|']
        for fig in FIGURES:
            for agent, figs in agents.items():
                stat = figs[fig.key]
                paper = PAPER.get(agent, {}).get(fig.key)
                ci = ('-' if stat.ci is None
                      else f'[{_fmt(stat.ci[0], fig.fmt)}, {_fmt(stat.ci[1], fig.fmt)}]')
                per_seed = ', '.join(
                    f'{s}: {_missing(fig.key) if v is None else _fmt(v, fig.fmt)}'
                    for s, v in sorted(stat.values.items()))
                lines.append(
                    f'| {fig.title} | {AGENT_TITLES.get(agent, agent)} | '
                    f'{"-" if paper is None else format(paper, "g")} | '
                    f'{_fmt(stat.mean, fig.fmt)} | {ci} | {_fmt(stat.iqm, fig.fmt)} | '
                    f'{per_seed} |')
        lines.append('')
    lines += ['Paper: ' + '; '.join(f'{k}: {v}' for k, v in PAPER_SOURCES.items()) + '.',
              'Mean and 95 % percentile-bootstrap interval over seeds '
              f'({BOOTSTRAP_RESAMPLES:,} resamples, RNG seed {BOOTSTRAP_SEED}); IQM at >= '
              f'{IQM_MIN_SEEDS} seeds; "never": no full evaluation lap (left out of the '
              'statistics). Definitions: `curla_trainer/study.py`.', '']
    return '\n'.join(lines)


# -- figures ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CurveSpec:
    """One figure of the study (drawn against training episodes and against steps)."""

    name: str
    title: str
    field: str
    evaluation: bool
    action: str
    ylabel: str
    paper_key: str = ''


CURVES = (
    CurveSpec('train_distance_laps', 'Training: distance travelled', 'laps', False, '',
              'distance (laps)', 'train_laps'),
    CurveSpec('train_avg_speed_kmh', 'Training: average speed', 'avg_speed_kmh', False, '',
              'average speed (km/h)', 'train_kmh'),
    CurveSpec('eval_distance_laps_mean', 'Evaluation: distance travelled, clip(mean)', 'laps',
              True, 'mean', 'distance (laps)', 'eval_laps_mean'),
    CurveSpec('eval_avg_speed_kmh_mean', 'Evaluation: average speed, clip(mean)',
              'avg_speed_kmh', True, 'mean', 'average speed (km/h)', 'eval_kmh_mean'),
    CurveSpec('eval_distance_laps_expected', 'Evaluation: distance travelled, E[clip(a)]',
              'laps', True, 'expected', 'distance (laps)'),
    CurveSpec('eval_avg_speed_kmh_expected', 'Evaluation: average speed, E[clip(a)]',
              'avg_speed_kmh', True, 'expected', 'average speed (km/h)'),
    CurveSpec('train_collisions_per_km', 'Training: collisions per km', 'collisions_per_km',
              False, '', 'collisions / km'),
)
X_AXES = {'episodes': ('train_episode', 'training episodes'),
          'steps': ('total_steps', 'training steps')}
GRID_POINTS = 300


def seed_curve(run: SeedRun, spec: CurveSpec, x_field: str,
               smoothing: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, EMA-smoothed y) of one seed's episodes of the curve's kind, in x order.

    (metrics.csv is in the order episodes ended, which with several workers is not the
    order of their training index.)
    """
    from curla_trainer.plots import ema_tensorboard

    chosen = sorted((r for r in run.records if r.evaluation == spec.evaluation
                     and (not spec.evaluation or r.eval_action == spec.action)),
                    key=lambda r: getattr(r, x_field))
    x = np.array([getattr(r, x_field) for r in chosen], dtype=float)
    y = np.array([float(getattr(r, spec.field)) for r in chosen], dtype=float)
    return x, ema_tensorboard(y, smoothing)


def band(curves: Sequence[tuple[np.ndarray, np.ndarray]],
         points: int = GRID_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(grid, mean, min, max) over seeds, each seed interpolated on the x all of them cover."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        empty = np.array([])
        return empty, empty, empty, empty
    lo = max(float(x[0]) for x, _ in curves)
    hi = min(float(x[-1]) for x, _ in curves)
    grid = np.linspace(lo, hi, points) if hi > lo else np.array([hi])
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.min(axis=0), ys.max(axis=0)


def plot_study(runs: Sequence[SeedRun], out_dir: str | os.PathLike,
               smoothing: float | None = None) -> list[Path]:
    """Every CURVES figure against episodes and steps, per arm: OUT/<arm>/<name>_by_<x>.png.

    The three agents overlaid: the mean over seeds of each seed's EMA-smoothed curve (the
    paper's 0.999, `plots.ema_tensorboard`), a min-max band over seeds, the paper's
    end-of-training value as a dotted line where it has one, the switch dashed.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from curla_trainer.plots import PAPER_SMOOTHING

    smoothing = PAPER_SMOOTHING if smoothing is None else smoothing
    written = []
    for arm in sorted({r.arm for r in runs}):
        arm_runs = [r for r in runs if r.arm == arm]
        agents = sorted({r.agent for r in arm_runs}, key=_agent_rank)
        out = Path(out_dir) / arm
        out.mkdir(parents=True, exist_ok=True)
        for spec in CURVES:
            for axis, (x_field, xlabel) in X_AXES.items():
                fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
                drawn = False
                for agent in agents:
                    seeds = [r for r in arm_runs if r.agent == agent]
                    grid, mean, low, high = band(
                        [seed_curve(r, spec, x_field, smoothing) for r in seeds])
                    if not len(grid):
                        continue
                    drawn = True
                    colour = AGENT_COLOURS.get(agent)
                    ax.fill_between(grid, low, high, color=colour, alpha=0.2, linewidth=0)
                    n = len(seeds)
                    ax.plot(grid, mean, color=colour, linewidth=1.8,
                            label=f'{AGENT_TITLES.get(agent, agent)} ({n} seed'
                                  f'{"" if n == 1 else "s"})')
                    paper = PAPER.get(agent, {}).get(spec.paper_key)
                    if paper is not None:
                        ax.axhline(paper, color=colour, linestyle=':', linewidth=1.2)
                    switch = _switch_x(seeds, x_field)
                    if switch is not None:
                        ax.axvline(switch, color=colour, linestyle='--', linewidth=0.8,
                                   alpha=0.6)
                if not drawn:
                    plt.close(fig)
                    continue
                ax.set_title(f'{spec.title} (arm {arm})')
                ax.set_xlabel(xlabel)
                ax.set_ylabel(spec.ylabel)
                ax.grid(True, alpha=0.3)
                ax.legend(title=f'mean, min-max band; EMA {smoothing:g}', loc='best',
                          fontsize='small')
                fig.text(0.99, 0.01, 'dotted: the paper; dashed: the switch', ha='right',
                         va='bottom', fontsize='x-small', alpha=0.7)
                fig.tight_layout()
                path = out / f'{spec.name}_by_{axis}.png'
                fig.savefig(path)
                plt.close(fig)
                written.append(path)
    return written


def _switch_x(seeds: Sequence[SeedRun], x_field: str) -> float | None:
    """Mean over seeds of the first stage-2 training row's x (None if none switched)."""
    xs = []
    for r in seeds:
        first = next((e for e in r.records if not e.evaluation and e.stage == 2), None)
        if first is not None:
            # The switch comes before that episode: its start, not its end.
            xs.append(first.train_episode if x_field == 'train_episode'
                      else first.total_steps - first.steps)
    return float(np.mean(xs)) if xs else None


def report(root: str | os.PathLike, out_dir: str | os.PathLike | None = None,
           markdown_file: str | os.PathLike | None = None,
           json_file: str | os.PathLike | None = None,
           echo: Callable[[str], None] = print) -> int:
    """`curla study report DIR`: print the table, draw the figures, from the tree alone."""
    runs = load_study(root)
    table = study_table(runs)
    text = markdown(table)
    echo(text)
    if markdown_file:
        Path(markdown_file).parent.mkdir(parents=True, exist_ok=True)
        Path(markdown_file).write_text(text)
    if json_file:
        Path(json_file).parent.mkdir(parents=True, exist_ok=True)
        Path(json_file).write_text(json.dumps(table_json(table), indent=2) + '\n')
    figures = plot_study(runs, Path(out_dir) if out_dir else Path(root) / 'figures')
    echo(f'curla study: {len(figures)} figures in '
         f'{Path(out_dir) if out_dir else Path(root) / "figures"}')
    return 0
