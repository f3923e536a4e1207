"""The trainer core: runs the curriculum's episodes one lockstep step at a time (no ROS).

Both the trainer node and the in-process loop drive this class: `next_plan(worker)` says
what that worker's next episode is, `begin(plan)` starts it, `on_step(status, stamp_ns,
worker)` turns each state's status into (reward, done) and, on the last state, the
episode's record, which is written to metrics.csv and TensorBoard and counted by the
curriculum. `save_state()` / `TrainerCore.resume()` make a run continue with the same
counters and stage.

Workers: with `workers` > 1 each worker has its own episode (plan, tracker, reward
function, step count), and calls for different workers may come interleaved in any order,
as a node receives them; the curriculum's module docstring has the schedule's rules. One
worker (worker 0, the default everywhere) is the sequential loop, call for call.
"""

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

from curla_sim.configtools import coerce_fields, field_defaults, section_config
from curla_sim.files import atomic_write_text
from curla_sim.track import DEFAULT_TRACK
from curla_trainer.curriculum import (
    Curriculum,
    CurriculumConfig,
    EpisodePlan,
    EvalSchedule,
    StartPolicy,
    SwitchMode,
    parse_eval_actions,
)
from curla_trainer.episode import (
    EpisodeRecord,
    EpisodeRules,
    EpisodeTracker,
    Termination,
    step_status,
)
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import (
    METRICS_FILE,
    MetricsWriter,
    TensorBoardLogger,
    read_records,
    truncate_after,
)
from curla_trainer.rewards import DEFAULT_CONFIG, RewardConfig, StepReward

STATE_FILE = 'trainer_state.json'


@dataclass(frozen=True)
class TrainerConfig:
    """What the trainer runs; the curriculum, reward and episode rules carry the paper's values."""

    agent: str = 'curla'
    """Curriculum agent: sca, onefold or curla (paper section 3.3)."""
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    """Episode counts, switch, evaluation cadence, traffic, start points."""
    reward: RewardConfig = DEFAULT_CONFIG
    """Reward constants and options (eqs 1-9)."""
    rules: EpisodeRules = field(default_factory=EpisodeRules)
    """Episode end rules (3 laps, |d| > 3 m, < 1 km/h for 5 s)."""
    checkpoint_every: int = 10
    """Save the agent and the trainer state every this many finished episodes."""
    tensorboard: bool = True
    """Write TensorBoard scalars under runs/NAME/tb."""
    track: str = DEFAULT_TRACK
    """Track the sim drives (recorded in the episode summaries for bag analysis)."""
    workers: int = 1
    """Rollout workers whose episodes run at once (each its own sim loop; one learner)."""

    def __post_init__(self):
        if self.checkpoint_every < 1:
            raise ConfigError(f'checkpoint_every must be >= 1, got {self.checkpoint_every}')
        if int(self.workers) != self.workers or self.workers < 1:
            raise ConfigError(f'workers must be an integer >= 1, got {self.workers}')


_CUR, _RULES = CurriculumConfig, EpisodeRules


@dataclass(frozen=True)
class TrainerParams:
    """The trainer's run parameters: the `curla_trainer` section of curla.yaml.

    A flat view of TrainerConfig, whose parts own the defaults and the checks
    (`trainer_config` builds it).
    """

    agent: str = TrainerConfig.agent
    """Curriculum agent: sca, onefold or curla (paper section 3.3)."""
    track: str = TrainerConfig.track
    """Track the sim drives (its lap length sets the start points)."""
    train_episodes: int = _CUR.train_episodes
    """Training episodes (paper: 3500)."""
    switch_episode: int = _CUR.switch_episode
    """Training episode where stage 2 starts (paper: 1500)."""
    eval_every: int = _CUR.eval_every
    """Training episodes between evaluation rounds, 0 = none (paper: 10)."""
    eval_episodes: int = _CUR.eval_episodes
    """Evaluation episodes per round."""
    traffic: int = _CUR.traffic
    """Traffic cars in a traffic stage."""
    traffic_share: float = _CUR.traffic_share
    """Share of a traffic stage's training episodes with traffic (1 = all, the paper)."""
    seed: int = _CUR.base_seed
    """Seed of training episode 0 (CurriculumConfig.base_seed)."""
    switch_mode: SwitchMode = _CUR.switch_mode
    """fixed (the paper) or gated (beyond the paper)."""
    start_policy: StartPolicy = _CUR.start_policy
    """checkpoint (the reference: the last 50 m reached) or lap_start."""
    gate_laps: float = _CUR.gate_laps
    """Gated switch: mean evaluation laps that trigger it."""
    total_steps: int = _CUR.total_steps
    """> 0: a budget of environment steps instead of train_episodes."""
    switch_step: int = _CUR.switch_step
    """With total_steps: switch here (0 = switch_fraction of the budget)."""
    switch_fraction: float = _CUR.switch_fraction
    """With total_steps: the switch as a fraction of the budget (paper: 1500/3500)."""
    eval_every_steps: int = _CUR.eval_every_steps
    """> 0: evaluate every this many training steps, not episodes."""
    max_episode_steps: int = _RULES.max_steps
    """Step cap of an episode, 0 = none (EpisodeRules.max_steps)."""
    laps: float = _RULES.laps_to_finish
    """Laps that end an episode (paper: 3)."""
    end_on_collision: bool = _RULES.end_on_collision
    """End a training episode at its first collision (not in the paper; EpisodeRules)."""
    checkpoint_every: int = TrainerConfig.checkpoint_every
    """Save the agent and the trainer state every this many finished episodes."""
    reward_json: str = ''
    """RewardConfig as JSON ('' = the defaults)."""
    evaluate_episodes: int = 0
    """> 0: run only this many evaluation episodes (`curla drive`)."""
    eval_actions: tuple[str, ...] = _CUR.eval_actions
    """Evaluation actions, one pass each per round: expected and/or mean."""
    workers: int = 1
    """Rollout workers: simulator loops feeding one learner (SB3's n_envs); over the graph
    each has a sim and an encoder of its own, under /w<k>."""

    def __post_init__(self):
        coerce_fields(self)


TRAINER_PARAMS = field_defaults(TrainerParams)
"""The trainer's run parameters and their defaults, as a mapping (launch, `trainer_config`)."""


def trainer_config(p: dict, switches_eval_action: bool = False) -> TrainerConfig:
    """The TrainerConfig of a trainer parameter section (TrainerParams; missing: defaults).

    `switches_eval_action`: the caller's loop hands each evaluation plan's `eval_action` to
    the agent (the in-process loop does). Without it more than one evaluation action is
    refused: the graph's agent node acts with its own `eval_expected_action` parameter and
    the trainer node does not switch it per episode yet, so a second pass would run with
    the first pass's action under the other's name.
    """
    t = section_config(TrainerParams, p)
    actions = parse_eval_actions(t.eval_actions)
    if len(actions) > 1 and not switches_eval_action:
        raise ConfigError(
            f'eval_actions {list(actions)}: this loop cannot switch the evaluation action '
            'per episode (the agent node acts with its eval_expected_action parameter); '
            'evaluate with one action, or train in-process (curla train --in-process, '
            'curla study run)')
    curriculum = CurriculumConfig(
        train_episodes=t.train_episodes, switch_episode=t.switch_episode,
        eval_every=t.eval_every, eval_episodes=t.eval_episodes, traffic=t.traffic,
        traffic_share=float(t.traffic_share),
        base_seed=t.seed, switch_mode=t.switch_mode, start_policy=t.start_policy,
        gate_laps=t.gate_laps, total_steps=t.total_steps, switch_step=t.switch_step,
        switch_fraction=float(t.switch_fraction), eval_every_steps=t.eval_every_steps,
        eval_actions=actions,
    )
    reward = (RewardConfig.from_dict(json.loads(t.reward_json)) if t.reward_json
              else RewardConfig())
    return TrainerConfig(
        agent=t.agent, curriculum=curriculum, reward=reward,
        rules=EpisodeRules(max_steps=t.max_episode_steps, laps_to_finish=float(t.laps),
                           end_on_collision=bool(t.end_on_collision)),
        checkpoint_every=t.checkpoint_every, track=t.track, workers=t.workers,
    )


def progress_line(record: EpisodeRecord, curriculum: Curriculum, states: int,
                  wall_s: float, workers: int = 1) -> str:
    """The one line per episode that `curla train`, `eval` and `drive` print.

    With several workers it names the record's worker after the kind.
    """
    kind = 'eval ' if record.evaluation else 'train'
    if record.evaluation and record.eval_action == 'mean':
        kind = 'eval mean'  # the paper's greedy clip(mean); plain 'eval' is E[clip(a)]
    if workers > 1:
        kind = f'{kind.rstrip()} w{record.worker}'
    return (f'episode {record.episode:>5} [{kind}] {curriculum.progress(record)} '
            f'stage {record.stage} '
            f'laps {record.laps:6.3f} {record.avg_speed_kmh:5.1f} km/h '
            f'collisions {record.collisions:>3} return {record.episode_return:8.2f} '
            f'{record.termination.value:<9} {states} steps '
            f'{states / max(wall_s, 1e-9):5.1f} steps/s')


def evaluation_schedule(p: dict, track_length_m: float) -> EvalSchedule | None:
    """With `evaluate_episodes` > 0 only that many evaluation episodes run (`curla drive`).

    They carry the one action of `eval_actions` (what `evaluate.eval_params` sets the
    agent to act with).
    """
    t = section_config(TrainerParams, p)
    if not t.evaluate_episodes:
        return None
    actions = parse_eval_actions(t.eval_actions)
    if len(actions) != 1:
        raise ConfigError(f'an evaluation runs one action; eval_actions is {list(actions)}')
    return EvalSchedule(t.agent, t.evaluate_episodes, t.traffic, t.seed,
                        track_length_m, action=actions[0])


class StepDecision(NamedTuple):
    """The trainer's answer to one state: its reward, whether it ends the episode, the record."""

    reward: float
    done: bool
    record: EpisodeRecord | None
    truncated: bool = False
    """Bootstrap the last state's value: a cut (step cap, abort, budget) or 3 laps done
    (`Termination.bootstraps`); False after a failure (off-lane, stopped)."""


class SettleGate:
    """True once a condition has held for `settle_s` without a break.

    The trainer starts the first episode only after every lockstep topic has had both ends
    for a while: one process seeing all endpoints does not mean the others' writers have
    matched their readers yet, and a step 0 lost that way stalls the first episode.
    """

    def __init__(self, settle_s: float):
        if settle_s < 0:
            raise ConfigError(f'settle_s must be >= 0, got {settle_s}')
        self.settle_s = settle_s
        self._since: float | None = None
        self.opened = False

    def update(self, ready: bool, now: float) -> bool:
        """Feed the condition at monotonic time `now`; return whether the gate is open.

        Once open it stays open; a `ready=False` before then starts the wait over.
        """
        if self.opened:
            return True
        if not ready:
            self._since = None
        elif self._since is None:
            self._since = now
        if self._since is not None and now - self._since >= self.settle_s:
            self.opened = True
        return self.opened


@dataclass
class _Episode:
    """One worker's episode in the trainer: what `begin` set up, what its states update."""

    plan: EpisodePlan
    tracker: EpisodeTracker
    reward_fn: StepReward
    train_steps_at_start: int
    """The run's training steps when it began, or when its evaluation round began (an
    evaluation's record keeps this count: the policy it evaluates)."""
    step_limit: int | None = None
    """The budget limit in force at its last state (the episode summary carries it)."""
    step: int = 0
    """States fed so far."""


def saved_curriculum(run_dir: str | os.PathLike,
                     track_length_m: float | None = None) -> Curriculum | None:
    """A run's last checkpoint of the curriculum (its trainer_state.json), None without one.

    A file that is not a trainer state is a ConfigError naming it.
    """
    path = Path(run_dir) / STATE_FILE
    if not path.exists():
        return None
    try:
        return Curriculum.from_json(path.read_text(), track_length_m=track_length_m)
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f'{path} is not a trainer state ({type(exc).__name__}: {exc})') from exc


class TrainerCore:
    """Curriculum + episode rules + reward + metrics for one run (`config.workers` loops)."""

    def __init__(self, config: TrainerConfig, track_length_m: float,
                 run_dir: str | os.PathLike | None = None, curriculum: Curriculum | None = None):
        self.config = config
        self.workers = int(config.workers)
        self.track_name = config.track
        self.curriculum = curriculum or Curriculum.from_name(
            config.agent, config.curriculum, track_length_m=track_length_m)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._metrics = self._tb = None
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._metrics = MetricsWriter(self.run_dir / METRICS_FILE)
            if config.tensorboard:
                self._tb = TensorBoardLogger(self.run_dir / 'tb')
        self._episodes: dict[int, _Episode] = {}
        """Each worker's current (or, once ended, last) episode."""
        self._t_start = time.time()
        self.records: list[EpisodeRecord] = []

    @classmethod
    def resume(cls, config: TrainerConfig, track_length_m: float,
               run_dir: str | os.PathLike) -> 'TrainerCore':
        """Continue a run from its saved state; metrics rows after it are dropped.

        So are the rows of episodes that were in flight at the save (several workers:
        `CurriculumState.lost_episodes`); the run goes on with fresh episodes.
        """
        run_dir = Path(run_dir)
        saved = saved_curriculum(run_dir, track_length_m)
        if saved is None:
            raise ConfigError(f'{run_dir} has no {STATE_FILE}; nothing to resume')
        if saved.agent.name != config.agent:
            raise ConfigError(f'{run_dir} trains {saved.agent.name!r}, not {config.agent!r}')
        # Counters and stage come from the saved state, the schedule from `config`, so a
        # resumed run may also be extended (a larger train_episodes).
        curriculum = Curriculum(saved.agent, config.curriculum, saved.state, track_length_m)
        ran_s = 0.0
        if (run_dir / METRICS_FILE).exists():
            truncate_after(run_dir / METRICS_FILE, curriculum.state.episodes_started,
                           drop=curriculum.state.lost_episodes)
            kept = read_records(run_dir / METRICS_FILE)
            ran_s = max((r.wall_time_s for r in kept), default=0.0)
        core = cls(config, track_length_m, run_dir, curriculum)
        # The run's clock goes on from its last kept row (the time stopped not counted),
        # so wall time to a result means the same in a resumed run as in one not stopped.
        core._t_start -= ran_s
        return core

    # --- episodes --------------------------------------------------------------------
    @property
    def finished(self) -> bool:
        """True once the curriculum has no episode left and none is in flight."""
        return self.curriculum.finished

    @property
    def plan(self) -> EpisodePlan | None:
        """Worker 0's running episode (None between episodes)."""
        return self.plan_of(0)

    def plan_of(self, worker: int) -> EpisodePlan | None:
        """A worker's running episode (None between episodes)."""
        ep = self._episodes.get(worker)
        return None if ep is None or ep.tracker.done else ep.plan

    def next_plan(self, worker: int = 0) -> EpisodePlan | None:
        """The episode `worker` would start now (None: nothing for it, or the run is done).

        Begin it before asking for another worker's (the curriculum numbers them at start).
        """
        self._check_worker(worker)
        return self.curriculum.next_episode(worker)

    def begin(self, plan: EpisodePlan) -> None:
        """Start `plan`'s episode on `plan.worker`: its next on_step is the state 0.

        Beginning a worker's running episode again restarts it (nothing of it counted).
        """
        self._check_worker(plan.worker)
        self.curriculum.begin(plan)
        limit = None if plan.evaluation else self.curriculum.steps_left_for(plan.worker)
        tracker = EpisodeTracker(self.config.rules)
        tracker.reset(step_limit=limit, training=not plan.evaluation)
        steps = (self.curriculum.round_start[1] if plan.evaluation
                 else self.curriculum.state.train_steps)
        self._episodes[plan.worker] = _Episode(
            plan, tracker, plan.step_reward(self.config.reward), steps, limit)

    def on_step(self, status: dict[str, float], stamp_ns: int, worker: int = 0) -> StepDecision:
        """Reward and done for one state of `worker`'s episode (state 0 first)."""
        ep = self._episodes.get(worker)
        if ep is None or ep.tracker.done:
            raise ConfigError(f'on_step() outside an episode of worker {worker}; call '
                              f'begin(next_plan({worker})) first')
        if not ep.plan.evaluation:
            # The budget left shrinks with the other workers' steps: set it for this state.
            ep.step_limit = self.curriculum.steps_left_for(worker)
            ep.tracker.set_step_limit(ep.step_limit)
        base = step_status(status, stamp_ns, 0.0)
        reason = ep.tracker.check(base)
        reward = 0.0
        if ep.step > 0:
            reward = ep.reward_fn(status['alpha'], status['d'], status['speed_kmh'],
                                  status['collision_intensity'], terminal=reason)
        outcome = ep.tracker.step(base._replace(reward=reward))
        if not ep.plan.evaluation:
            self.curriculum.observe_laps(base.laps, worker)
        ep.step += 1
        record = self._finish(ep) if outcome.done else None
        truncated = outcome.done and outcome.reason.bootstraps
        return StepDecision(reward, outcome.done, record, truncated)

    def abort(self, reason: Termination = Termination.ABORTED,
              worker: int = 0, empty: bool = False) -> EpisodeRecord | None:
        """End `worker`'s episode from outside (a stalled loop, Ctrl-C); returns its record.

        None when it is not running, or has no state yet (nothing to record: it stays
        begun, to be begun again), unless `empty`: then that one ends too, with a record
        of no steps (its worker is gone, and a begun number must end in a row, or
        metrics.csv would have a hole).
        """
        ep = self._episodes.get(worker)
        if ep is None or ep.tracker.done or (ep.step == 0 and not empty):
            return None
        ep.tracker.abort(reason)
        return self._finish(ep)

    def _finish(self, ep: _Episode) -> EpisodeRecord:
        plan = ep.plan
        record = ep.tracker.record(**plan.record_fields(),
                                   wall_time_s=time.time() - self._t_start)
        self.curriculum.report(record.episode, record.evaluation, record.laps, record.steps,
                               worker=plan.worker)
        # A training record counts the run's steps with its own; an evaluation keeps the
        # count its round started at (the policy it evaluates).
        record.total_steps = (ep.train_steps_at_start if plan.evaluation
                              else self.curriculum.state.train_steps)
        if self._metrics is not None:
            self._metrics.write(record)
        if self._tb is not None:
            self._tb.log(record)
        self.records.append(record)
        return record

    def _check_worker(self, worker: int) -> None:
        if not 0 <= worker < self.workers:
            raise ConfigError(f'worker {worker} of a run of {self.workers} worker(s); valid: '
                              f'0 to {self.workers - 1}')

    @property
    def checkpoint_due(self) -> bool:
        """True right after every checkpoint_every-th finished episode, and at the end.

        Ask right after an on_step or abort that returned a record. With several workers
        the count is of every worker's finished episodes, and the state saved then counts
        only those: the episodes still in flight are lost to a resume.
        """
        if not self.curriculum.saves_checkpoints:
            return False
        done = self.curriculum.state.episodes_done
        return done > 0 and (done % self.config.checkpoint_every == 0 or self.finished)

    # --- persistence -----------------------------------------------------------------
    def state_text(self) -> str:
        """The trainer state as saved now (trainer_state.json's text)."""
        return self.curriculum.to_json()

    def save_state(self, text: str | None = None) -> Path | None:
        """Write the trainer state atomically (call after the agent checkpoint).

        `text` is a `state_text()` taken when the checkpoint was due: a caller that saves
        the agent asynchronously while other workers go on saves the state of that moment.
        """
        if self.run_dir is None:
            return None
        path = self.run_dir / STATE_FILE
        atomic_write_text(path, self.curriculum.to_json() if text is None else text)
        return path

    def summary(self, record: EpisodeRecord, sim_episode: int | None = None) -> str:
        """The per-episode summary published on /trainer/episode (JSON).

        `sim_episode` is the sim's id of the episode's states (what status and reward
        messages carry); it differs from `episode` after a restarted episode. Ask before
        the record's worker begins its next episode: `step_limit` is its episode's last.
        """
        row = record.as_row()
        if sim_episode is not None:
            row['sim_episode'] = int(sim_episode)
        row['finished'] = self.finished
        row['rules'] = asdict(self.config.rules)
        ep = self._episodes.get(record.worker)
        row['step_limit'] = ep.step_limit if ep is not None else None
        row['track'] = self.track_name
        return json.dumps(row)

    def close(self) -> None:
        """Flush and close metrics and TensorBoard files."""
        if self._metrics is not None:
            self._metrics.close()
        if self._tb is not None:
            self._tb.close()
